"""render(): PPS -> VWS -> CS for one frame, running only the stages the scene calls for.

Stage record (``RenderResult.stages``), in pipeline order:
  setup           every frame: the view's geometry, the transfer function, the lighting and
                  the caches' lookups (what :func:`prepare` does besides its stages)
  gradient        only for composite mode with shading; cached per (volume, operator)
  classify        composite + pre: the classified volume, cached per (volume, TF, step);
                  composite + post: the lookup table only (voxels classified per sample);
                  skipped for MIP / MinIP / average, which show the raw scalar
  shade           composite + pre + shading: per frame (the headlight moves with the view);
                  composite + post + shading: done per sample inside the warp; else skipped
  octree          composite mode only; built per (region, TF, step, threshold) and cached;
                  not used where it cannot pay (fewer than 10 % empty leaves) unless forced
  warp_composite  the permutation warp with resampling and front-to-back compositing
  finish          accumulators -> RGBA image
Each record says ran / cached / skipped, the milliseconds, and why.  :data:`PPS_STAGES` names
the PPS's records among them.

:func:`prepare` runs the PPS stages, one helper per stage (``_gradient_stage``,
``_classify_stage``, ``_shade_stage``, ``_octree_stage``), each returning its product and
its :class:`~renderer.record.Stage`; :func:`render_plan` runs the warp of a prepared plan.
The parameters live in :mod:`renderer.params`, the record in :mod:`renderer.record`; both
are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import classify as classify_stage
from . import composite, normals as normals_stage, octree as octree_stage, shade as shade_stage
from ._kernels import readonly
from ._kernels.raycast import MODE_OVER_POST, MODE_OVER_PRE
from ._kernels.sampling_ref import shaded_rows
from .gradient import gradient
from .params import (  # noqa: F401  (re-exported: the server and web tiers import them from here)
    CLASSIFICATIONS, MODE_CODES, PARAM_CHOICES, PARAM_RANGES, RenderParams, coerce_inputs, kernel_mode,
    resolve_tf,
)
from .record import Clock, RenderResult, Stage
from .transfer import TransferFunction
from .view import Geometry, make_geometry
from .volume import Volume
from .warp import FILTERS, warp_composite

__all__ = [
    "PARAM_CHOICES", "PARAM_RANGES", "PPS_STAGES", "FramePlan", "RenderParams", "RenderResult", "Stage", "prepare",
    "render", "render_plan", "warp_stage",
]


#: The records of the PPS stages (what a table of a frame's preparation sums).
PPS_STAGES = ("gradient", "classify", "shade", "octree")


@dataclass
class FramePlan:
    """What one warp needs, after deciding which stages run (one brick or the whole volume)."""

    geom: Geometry
    mode: int
    filt: int
    data4: np.ndarray
    data_off: tuple[int, int, int]  # x, y, z data index of data4[0, 0, 0]
    lut: np.ndarray | None
    lut_lo: float
    lut_scale: float
    shading_in_warp: bool
    light: np.ndarray
    lighting: shade_stage.Lighting
    ert: float
    grey: bool
    tree: octree_stage.Octree | None
    stages: list[Stage]
    vtab: np.ndarray | None = None  # per-value classification (integer scalars, pre)
    vbase: int = 0
    quant: normals_stage.Quantised | normals_stage.Packed | None = None  # quantised gradients over data4
    stab: np.ndarray | None = None  # this frame's shading table per code


def whole_region(volume: Volume) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """(start, stop) data index box (x, y, z) of the whole volume."""
    return (0, 0, 0), tuple(volume.shape[::-1])  # type: ignore[return-value]


def _slices(start, stop):
    return (slice(start[2], stop[2]), slice(start[1], stop[1]), slice(start[0], stop[0]))


@dataclass(frozen=True, eq=False)
class _Scope:
    """What every stage of one :func:`prepare` call reads."""

    volume: Volume
    params: RenderParams
    backend: str
    start: tuple[int, int, int]  # data index box [start, stop), x y z
    stop: tuple[int, int, int]
    scalar: np.ndarray  # the box's voxels, [nz, ny, nx, 1] (a view of volume.data)

    @property
    def composite(self) -> bool:
        return self.params.mode == "composite"

    @property
    def rkey(self):
        return (self.start, self.stop)

    @property
    def whole(self) -> bool:
        return self.rkey == whole_region(self.volume)

    @property
    def step_ratio(self) -> float:
        """Sample step over the reference step (the smallest spacing)."""
        return 1.0 / self.params.sampling


@dataclass
class _Classes:
    """What the classify stage hands on: the TF's lookup table (composite mode), and for
    pre-classification either the per-value table ``vtab`` (integer scalars, classified per
    corner in the warp) or the classified RGBA volume [nz, ny, nx, 4]."""

    lut: np.ndarray | None = None
    lut_lo: float = 0.0
    lut_scale: float = 1.0
    vtab: np.ndarray | None = None
    vbase: int = 0
    classified: np.ndarray | None = None


def _region_gradient(volume: Volume, start, stop, operator: str) -> np.ndarray:
    """Gradient of a region equal to the whole volume's there: computed with a one-voxel
    ghost where the region has a neighbour, cropped after."""
    n = volume.shape[::-1]
    g0 = [max(0, a - 1) for a in start]
    g1 = [min(m, b + 1) for b, m in zip(stop, n)]
    g = gradient(volume.data[_slices(g0, g1)], volume.spacing, operator)
    crop = tuple(slice(a - ga, a - ga + (b - a)) for a, b, ga in zip(start[::-1], stop[::-1], g0[::-1]))
    return np.ascontiguousarray(g[crop])


def _cached(volume: Volume, key, build, shared=None):
    """(value, "cached" | "ran") of ``volume.cache[key]``, building it on a miss.

    ``shared`` = (array_of, wrap) for a value that depends on the voxels alone: with
    ``volume.shared`` set, its array (``array_of(value)``) is looked up there first and put
    there after a build, so that every process keeps one copy; ``wrap(array)`` makes the
    value again.  "cached" then also means another process built it."""
    hit = volume.cache.get(key)
    if hit is not None:
        return hit, "cached"
    if shared is None:
        return volume.cache.put(key, build()), "ran"
    array_of, wrap = shared
    store = volume.shared
    a = None if store is None else store.get(key)
    if a is not None:
        return volume.cache.put(key, wrap(a)), "cached"
    a = array_of(build())
    if store is not None:
        a = store.put(key, a)  # the shared copy, or ``a`` itself where none can be written
    # read-only whichever it is, as a shared block comes back: the kernels that read it see
    # one numba type in every process, so a render server's first frames compile nothing that
    # its warm-up (private volumes) did not
    return volume.cache.put(key, wrap(readonly(a))), "ran"


def _leaf_stats(sc: _Scope, data: np.ndarray):
    """The octree leaves' per-channel (min, max) of ``data`` [nz, ny, nx, C], cached per region
    and leaf edge (composite frames and MIP / MinIP can use different edges)."""
    leaf = octree_stage.leaf_size(data.shape[:3], sc.composite)
    key = ("leafstats", sc.backend, sc.rkey, data.shape[3], leaf)
    return _cached(sc.volume, key, lambda: octree_stage.leaf_stats(data, sc.backend, leaf))[0]


def prepare(volume: Volume, params: RenderParams, backend: str = "numba", region=None, geom=None) -> FramePlan:
    """Run the PPS stages the scene calls for on ``region`` (default: the whole volume)."""
    if geom is None:
        geom = make_geometry(volume.shape, params.view, volume.spacing, params.sampling)
    start, stop = whole_region(volume) if region is None else region
    start, stop = tuple(int(a) for a in start), tuple(int(b) for b in stop)
    sc = _Scope(volume, params, backend, start, stop, volume.data[_slices(start, stop)][..., None])
    lighting = params.lighting
    light = shade_stage.headlight(geom.R)
    tf = resolve_tf(volume, params.tf) if sc.composite else None
    pre_table = None
    table_ms = 0.0  # the per-value table is classification: its time goes to that stage
    # exact normals shade the classified voxels: a shaded frame with them uses no table
    if sc.composite and params.classification == "pre" and not (params.shading and params.normals == "exact"):
        clock = Clock()
        pre_table = classify_stage.value_table(volume, tf, sc.step_ratio, backend)
        table_ms = clock.elapsed()
    # quantised normals where the warp can use them: post-classification, or pre-classified
    # integer scalars (classified per corner); float volumes shade the classified voxels
    exact = params.normals == "exact" or (params.classification == "pre" and pre_table is None)

    grad, codes, gstage = _gradient_stage(sc, exact)
    per_value = pre_table if (codes is not None or not params.shading) else None
    classes, cstage = _classify_stage(sc, tf, per_value)
    cstage.ms += table_ms
    data4, stab, sstage = _shade_stage(sc, classes, grad, codes, light, lighting)
    tree, ostage = _octree_stage(sc, tf, classes, data4, codes, stab)
    return FramePlan(
        geom, kernel_mode(params), FILTERS[params.filter], data4, start, classes.lut, classes.lut_lo,
        classes.lut_scale, sc.composite and params.shading and (params.classification == "post" or stab is not None),
        light, lighting, float(params.ert) if sc.composite else 1.0, tf.is_grey if sc.composite else True, tree,
        [gstage, cstage, sstage, ostage], classes.vtab, classes.vbase, codes, stab,
    )


def _gradient_stage(sc: _Scope, exact: bool):
    """(grad, codes, Stage): the region's float32 gradient [nz, ny, nx, 3] where the exact
    shading path needs it, else its quantised gradients (pre-classification: the direction
    codes, ``normals.Quantised``; post: the packed gradients, ``normals.Packed``); both None
    without shading."""
    p = sc.params
    if not (sc.composite and p.shading):
        why = "shading off" if sc.composite else f"mode {p.mode} needs no gradient"
        return None, None, Stage("gradient", "skipped", 0.0, why)
    clock = Clock()
    if exact:
        grad, status = _cached(sc.volume, ("gradient", p.gradient, sc.rkey),
                               lambda: _region_gradient(sc.volume, sc.start, sc.stop, p.gradient),
                               shared=(lambda g: g, lambda g: g))
        return grad, None, Stage("gradient", status, clock.lap(), f"{p.gradient} differences (shading on, exact normals)")
    packed = p.classification == "post"
    codes, status = _cached(sc.volume, ("normals", p.gradient, sc.rkey, sc.backend, packed),
                            lambda: normals_stage.encode_region(sc.volume, sc.start, sc.stop, p.gradient, sc.backend,
                                                                packed),
                            shared=(lambda q: q.codes, lambda a: normals_stage.wrap(sc.volume, a, packed)))
    what = ("packed (a shared exponent, three 9-bit mantissas), 4 bytes per voxel" if packed
            else f"{normals_stage.CODES} directions, 2 bytes per voxel")
    return None, codes, Stage("gradient", status, clock.lap(), f"{p.gradient} differences, quantised ({what})")


def _classify_stage(sc: _Scope, tf: TransferFunction | None, per_value) -> tuple[_Classes, Stage]:
    """The TF's table; pre-classification: the per-value table ``per_value`` = (vtab, vbase)
    where given, else the classified volume (cached per TF, step and region)."""
    p = sc.params
    if not sc.composite:
        return _Classes(), Stage("classify", "skipped", 0.0, f"mode {p.mode} shows the raw scalar")
    clock = Clock()
    lut = classify_stage.table(sc.volume, tf, sc.step_ratio)
    if p.classification == "post":
        return _Classes(*lut), Stage("classify", "ran", clock.lap(),
                                     f"post-classification table, tf {tf.name}; per sample in the warp")
    if per_value is not None:
        vtab, vbase = per_value
        return _Classes(*lut, vtab=vtab, vbase=vbase), Stage(
            "classify", "ran", clock.lap(),
            f"pre-classification, tf {tf.name}: table of {len(vtab)} values, voxels classified per sample in the warp")
    classified, cached = classify_stage.classify(sc.volume, tf, sc.step_ratio, sc.backend, None if sc.whole else sc.rkey)
    return _Classes(*lut, classified=classified), Stage("classify", "cached" if cached else "ran", clock.lap(),
                                                        f"pre-classification, tf {tf.name}")


def _shade_stage(sc: _Scope, classes: _Classes, grad, codes, light, lighting):
    """(data4, stab, Stage): the data the warp reads and this frame's shading table per
    normal code (pre-classified integer scalars with quantised normals), else None."""
    p = sc.params
    if not sc.composite:
        return sc.scalar, None, Stage("shade", "skipped", 0.0, f"mode {p.mode} is unshaded")
    if not p.shading:
        data4 = sc.scalar if classes.classified is None else classes.classified
        return data4, None, Stage("shade", "skipped", 0.0, "shading off")
    clock = Clock()
    if classes.vtab is not None:
        stab = normals_stage.shading_table(light, lighting, sc.backend)
        return sc.scalar, stab, Stage("shade", "ran", clock.lap(), "per-frame table of the quantised normals; "
                                      "each corner shaded in the warp")
    if classes.classified is not None:
        data4 = shade_stage.shade(classes.classified, grad, light, lighting, sc.backend)
        return data4, None, Stage("shade", "ran", clock.lap(), "per voxel, headlight (exact normals)")
    if codes is None:
        data4, _ = _cached(sc.volume, ("scalar+gradient", p.gradient, sc.rkey),
                           lambda: np.concatenate([sc.scalar.astype(np.float32), grad], axis=-1))
        return data4, None, Stage("shade", "ran", clock.lap(), "per sample inside the warp (post-classification)")
    return sc.scalar, None, Stage("shade", "ran", clock.lap(), "per sample inside the warp (post-classification), "
                                  "gradients unpacked from the quantised words")


def _octree_stage(sc: _Scope, tf: TransferFunction | None, classes: _Classes, data4: np.ndarray, codes, stab):
    """(tree or None, Stage): MIP / MinIP leaves over the scalar range, or the composite
    leaves over what the warp reads (cached per TF, step, threshold, region, backend)."""
    p = sc.params
    if not sc.composite:
        if p.mode == "average" or p.octree == "off":
            why = "average visits every sample" if p.octree != "off" else "octree off"
            return None, Stage("octree", "skipped", 0.0, why)
        clock = Clock()
        tree, status = _cached(sc.volume, ("minmax-tree", sc.backend, sc.rkey),
                               lambda: octree_stage.minmax(_leaf_stats(sc, sc.scalar), sc.scalar.shape[:3],
                                                           sc.backend))
        return tree, Stage("octree", status, clock.lap(), f"{p.mode}: leaps over leaves that cannot change the ray")
    step = float(sc.step_ratio)
    stats = None  # the leaves' scalar statistics, where a build needs them: in the stage's time

    def scalar_stats():
        return _leaf_stats(sc, sc.scalar)

    if classes.vtab is not None:
        stats = scalar_stats
        src, key = data4, ("pre-table", tf.key, step)
    elif classes.classified is not None:
        src, key = classes.classified, ("classified", tf.key, step)
    else:
        if data4.shape[3] == 1:
            stats = scalar_stats
        src, key = data4, ("post", tf.key, step, p.shading, p.gradient)
    return _octree(sc, src, classes, key + (sc.rkey, sc.backend), stats,
                   lambda t: _frame_leaves(sc, classes, t, codes, stab))


def _frame_leaves(sc: _Scope, classes: _Classes, tree, codes, stab):
    """The leaves this frame renders with: the tree itself unshaded; shaded, its homogeneous
    leaves stay constant only where their normals are flat (quantised normals: every corner
    shades to ka + kd, no highlight) or, with exact normals, post-classified (the constant
    holds the gradient too); elsewhere they are sampled (emptiness does not depend on the view)."""
    p = sc.params
    if not p.shading:
        return tree
    if codes is None:
        if classes.vtab is None and classes.classified is None:
            return tree  # post-classification with exact gradients: the constant is (scalar, gradient)
        return octree_stage.without_shortcut(tree)
    if not tree.homogeneous_fraction:
        return tree
    flat, _ = _cached(sc.volume, ("flat-leaves", p.gradient, sc.rkey, sc.backend, tree.leaf_size, codes.flat),
                      lambda: octree_stage.flat_leaves(codes.codes, codes.flat, tree.flag.shape, tree.leaf_size,
                                                       sc.backend))
    variant = octree_stage.shaded_leaves(tree, flat, ("flat", p.gradient, codes.flat))
    if classes.vtab is None:
        return variant  # post-classification: the warp shades the constant's zero gradient
    key = tuple(float(v) for v in stab[codes.flat])  # (ka + kd, 0): the flat code's shading
    return octree_stage.with_constants(variant, key, lambda: _flat_constants(variant, classes, stab[codes.flat]))


def _flat_constants(tree, classes: _Classes, flat_shading) -> np.ndarray:
    """float32 [nbz, nby, nbx, 4]: each homogeneous leaf's value classified through the
    per-value table and shaded as the warp shades a corner of the flat code, whose row of
    the shading table is ``flat_shading`` (:func:`renderer._kernels.sampling_ref.shaded_rows`)."""
    homogeneous = tree.flag == octree_stage.LEAF_HOMOGENEOUS
    k = np.clip(tree.leaf_min[homogeneous].astype(np.int64) - classes.vbase, 0, len(classes.vtab) - 1)
    out = tree.hconst.copy()
    # row by row, so shading the table's V rows and picking the leaves' rows gives the same
    # values as shading each leaf's row: whichever is fewer rows (a TF change pays it)
    vtab = np.asarray(classes.vtab, dtype=np.float64)
    flat = flat_shading.astype(np.float64)
    rows = shaded_rows(vtab, flat)[k] if len(vtab) < k.size else shaded_rows(vtab[k], flat)
    out[homogeneous] = rows.astype(np.float32)
    return out


def _octree(sc: _Scope, src: np.ndarray, classes: _Classes, key, stats, frame_leaves):
    """(tree or None, Stage): the composite leaves over ``src`` from the cache or built (with
    the leaf statistics ``stats()`` where ``stats`` is given); not
    used under ``octree=auto`` where fewer than ``MIN_EMPTY_FRACTION`` of them are empty or
    homogeneous in the leaves of this frame (``frame_leaves`` of the tree)."""
    p = sc.params
    if p.octree == "off":
        return None, Stage("octree", "skipped", 0.0, "octree off")
    last = ("octree-last", key[0], sc.rkey, sc.backend)  # this region's latest tree of the kind: its structure
    key = ("octree", p.octree_threshold) + key
    clock = Clock()
    tree = sc.volume.cache.get(key)
    status = "cached"
    if tree is None:
        tree = octree_stage.build(src, p.octree_threshold, p.classification == "pre", classes.lut, classes.lut_lo,
                                  classes.lut_scale, sc.backend, vtab=classes.vtab, vbase=classes.vbase,
                                  stats=None if stats is None else stats(),
                                  like=sc.volume.cache.get(last))
        tree.build_ms = clock.elapsed()
        sc.volume.cache.put(key, tree)
        sc.volume.cache.put(last, tree)
        status = "ran"
    how = " (the structure of the previous TF's tree: same flags)" if tree.reused else ""
    built = tree.build_ms
    tree = frame_leaves(tree)  # shaded frames: fewer homogeneous leaves
    ms = clock.elapsed()
    frac = tree.empty_fraction
    homog = tree.homogeneous_fraction  # their samples are read as a constant
    constant = f", {100 * homog:.0f}% homogeneous" if homog else ""
    detail = (f"threshold {p.octree_threshold:g}/255, {100 * frac:.0f}% of leaves empty{constant}, "
              f"built in {built:.1f} ms{how}")
    if p.octree == "auto" and frac + homog < octree_stage.MIN_EMPTY_FRACTION:
        return None, Stage("octree", "skipped", ms, f"cannot pay: {detail}")
    return tree, Stage("octree", status, ms, f"used: {detail}")


def render_plan(plan: FramePlan, lo=None, hi=None, backend: str = "numba", window=None, clip: bool = False):
    """The warp + composite of one prepared plan over the owned virtual box [lo, hi);
    ``clip``: the subframe is the finished frame (``warp_composite``'s ``clip``)."""
    return warp_composite(
        plan.data4, plan.geom, plan.mode, plan.filt, lo=lo, hi=hi, lut=plan.lut, lut_lo=plan.lut_lo,
        lut_scale=plan.lut_scale, shading=plan.shading_in_warp, light=plan.light,
        lighting=plan.lighting, ert=plan.ert, window=window, data_off=plan.data_off, tree=plan.tree,
        backend=backend, vtab=plan.vtab, vbase=plan.vbase, quant=plan.quant, stab=plan.stab, clip=clip,
    )


def warp_stage(plan: FramePlan, sub, ms: float, filter_name: str) -> Stage:
    """The warp_composite record of ``sub`` (a Subframe), ``ms`` milliseconds."""
    if plan.mode in (MODE_OVER_PRE, MODE_OVER_POST):
        ert_note = f"early ray termination at alpha >= {plan.ert:g}"
    else:
        ert_note = "no early termination"
    leap = f", {sub.leapt} screen voxels leapt by the octree" if plan.tree is not None else ""
    return Stage("warp_composite", "ran", ms, f"{filter_name}, {sub.owned} samples{leap}, {ert_note}")


def render(volume: Volume, params: RenderParams | None = None, backend: str = "numba", **kw) -> RenderResult:
    """Render one frame.  ``params`` fields may also be given as keywords.

    Returns the float32 premultiplied RGBA image (rows = screen y, columns = screen x) and
    the stage record.  ``backend="numpy"`` runs the plain-numpy twins of every kernel.
    """
    clock = Clock()
    volume, params = coerce_inputs(volume, params, kw)
    plan = prepare(volume, params, backend)
    # what prepare() did besides its stages (the view's geometry, the transfer function, the
    # lighting, the caches' lookups) is the renderer's work too: a stage of its own, so that
    # the record adds up to the frame's time
    setup_ms = max(0.0, clock.lap() - sum(s.ms for s in plan.stages))
    sub = render_plan(plan, backend=backend, clip=True)  # one subframe: the finished image
    stages = [Stage("setup", "ran", setup_ms, "view geometry, transfer function, lighting, cache lookups"),
              *plan.stages]
    stages.append(warp_stage(plan, sub, clock.lap(), params.filter))
    st = volume.stats
    image = composite.finish(sub, plan.geom.image_shape, plan.mode, st["vmin"], st["vmax"], consume=True,
                             backend=backend)
    stages.append(Stage("finish", "ran", clock.lap(), "accumulators to RGBA"))
    return RenderResult(image, stages, plan.geom, sub.owned, sub.visited, plan.grey, plan.ert,
                        {"leapt": sub.leapt, "octree_used": plan.tree is not None})
