"""render(): PPS -> VWS -> CS for one frame, running only the stages the scene calls for.

Stage record (``RenderResult.stages``), in pipeline order:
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
Each record says ran / cached / skipped, the milliseconds, and why.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from . import classify as classify_stage
from . import composite, normals as normals_stage, octree as octree_stage, shade as shade_stage
from ._kernels.raycast import MODE_AVERAGE, MODE_MINIP, MODE_MIP, MODE_OVER_POST, MODE_OVER_PRE
from .gradient import GRADIENTS, gradient
from .transfer import PRESETS, TransferFunction, preset
from .view import Geometry, View, make_geometry
from .volume import Volume
from .warp import FILTERS, warp_composite

CLASSIFICATIONS = ("pre", "post")
MODE_CODES = {"mip": MODE_MIP, "minip": MODE_MINIP, "average": MODE_AVERAGE}

#: Registries of the choice-valued parameters: the CLI, the API schema and the HTML form
#: are generated from these, never typed twice.
PARAM_CHOICES = {
    "mode": composite.MODES,
    "filter": tuple(FILTERS),
    "classification": CLASSIFICATIONS,
    "gradient": GRADIENTS,
    "tf": PRESETS,
    "octree": octree_stage.OCTREE_MODES,
    "normals": normals_stage.NORMALS,
}
#: Numeric parameters: (minimum, maximum, minimum is exclusive).  Angles are any finite number.
PARAM_RANGES = {
    "ert": (0.0, 1.0, True),
    "sampling": (0.25, 4.0, False),
    "ka": (0.0, 1.0, False),
    "kd": (0.0, 1.0, False),
    "ks": (0.0, 1.0, False),
    "shininess": (1.0, 256.0, False),
    "octree_threshold": (0.0, 255.0, False),
}


@dataclass(frozen=True)
class RenderParams:
    """Everything that selects an image.  Field names are the API's and the CLI's."""

    rx: float = 0.0
    ry: float = 0.0
    rz: float = 0.0
    mode: str = "composite"
    filter: str = "trilinear"
    classification: str = "pre"
    tf: str | TransferFunction = "grey"
    shading: bool = False
    gradient: str = "central"
    ka: float = 0.3
    kd: float = 0.6
    ks: float = 0.3
    shininess: float = 20.0
    ert: float = 0.99
    sampling: float = 1.0
    octree: str = "auto"
    octree_threshold: float = 0.0
    normals: str = "quantized"

    def __post_init__(self) -> None:
        View(self.rx, self.ry, self.rz)  # validates the angles
        _choice("mode", self.mode, composite.MODES)
        _choice("filter", self.filter, tuple(FILTERS))
        _choice("classification", self.classification, CLASSIFICATIONS)
        _choice("gradient", self.gradient, GRADIENTS)
        if isinstance(self.tf, str):
            _choice("tf", self.tf, PRESETS)
        elif not isinstance(self.tf, TransferFunction):
            raise ValueError("tf must be a preset name or a TransferFunction")
        if not (isinstance(self.ert, (int, float)) and 0.0 < self.ert <= 1.0):
            raise ValueError(f"ert (early ray termination opacity) must be in (0, 1], got {self.ert!r}")
        if not (isinstance(self.sampling, (int, float)) and math.isfinite(self.sampling) and 0.25 <= self.sampling <= 4.0):
            raise ValueError(f"sampling must be in [0.25, 4], got {self.sampling!r}")
        shade_stage.Lighting(self.ka, self.kd, self.ks, self.shininess)
        _choice("octree", self.octree, octree_stage.OCTREE_MODES)
        _choice("normals", self.normals, normals_stage.NORMALS)
        if not (isinstance(self.octree_threshold, (int, float)) and 0.0 <= self.octree_threshold <= 255.0):
            raise ValueError(f"octree_threshold must be in [0, 255], got {self.octree_threshold!r}")

    @property
    def view(self) -> View:
        return View(self.rx, self.ry, self.rz)

    @property
    def lighting(self) -> shade_stage.Lighting:
        return shade_stage.Lighting(self.ka, self.kd, self.ks, self.shininess)

    def with_(self, **kw) -> "RenderParams":
        return replace(self, **kw)


def _choice(name: str, value, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(str, allowed))}, got {value!r}")


@dataclass
class Stage:
    name: str
    status: str  # "ran", "cached" or "skipped"
    ms: float = 0.0
    why: str = ""

    @property
    def ran(self) -> bool:
        return self.status != "skipped"


@dataclass
class RenderResult:
    image: np.ndarray  # float32 [rows, cols, 4], premultiplied RGBA, rows = screen y
    stages: list[Stage]
    geometry: Geometry
    samples: int  # owned (resampled) screen voxels = object voxels of the virtual grid
    visited: int  # screen voxels whose ownership was tested
    grey: bool  # every pixel has r == g == b
    ert: float
    info: dict = field(default_factory=dict)

    @property
    def total_ms(self) -> float:
        return sum(s.ms for s in self.stages)

    def stage(self, name: str) -> Stage:
        return next(s for s in self.stages if s.name == name)

    def stages_header(self) -> str:
        """Compact 'name=status' list for an HTTP header or a log line."""
        return ", ".join(f"{s.name}={s.status}" for s in self.stages)

    def summary(self) -> dict:
        return {
            "ms": round(self.total_ms, 3),
            "stages": [asdict(s) for s in self.stages],
            "samples": self.samples,
            "visited": self.visited,
            "ert": self.ert,
            "image_shape": list(self.image.shape[:2]),
            **self.info,
        }


class _Clock:
    def __init__(self):
        self.t = time.perf_counter()

    def lap(self) -> float:
        now = time.perf_counter()
        ms, self.t = (now - self.t) * 1e3, now
        return ms


def resolve_tf(volume: Volume, tf) -> TransferFunction:
    if isinstance(tf, TransferFunction):
        return tf
    st = volume.stats
    return preset(tf, st["vmin"], st["vmax"], st)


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
    quant: normals_stage.Quantised | None = None  # quantised gradients over data4
    stab: np.ndarray | None = None  # this frame's shading table per code


def whole_region(volume: Volume) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """(start, stop) data index box (x, y, z) of the whole volume."""
    return (0, 0, 0), tuple(volume.shape[::-1])  # type: ignore[return-value]


def _slices(start, stop):
    return (slice(start[2], stop[2]), slice(start[1], stop[1]), slice(start[0], stop[0]))


def _region_gradient(volume: Volume, start, stop, operator: str) -> np.ndarray:
    """Gradient of a region equal to the whole volume's there: computed with a one-voxel
    ghost where the region has a neighbour, cropped after."""
    n = volume.shape[::-1]
    g0 = [max(0, a - 1) for a in start]
    g1 = [min(m, b + 1) for b, m in zip(stop, n)]
    g = gradient(volume.data[_slices(g0, g1)], volume.spacing, operator)
    crop = tuple(slice(a - ga, a - ga + (b - a)) for a, b, ga in zip(start[::-1], stop[::-1], g0[::-1]))
    return np.ascontiguousarray(g[crop])


def _cached(volume: Volume, key, build):
    """(value, "cached" | "ran") of ``volume.cache[key]``, building it on a miss."""
    hit = volume.cache.get(key)
    if hit is not None:
        return hit, "cached"
    return volume.cache.put(key, build()), "ran"


def _gradient_stage(volume, params, start, stop, rkey, needed, composite_mode, exact, backend):
    """The float32 gradient of the region, only where the exact shading path needs it."""
    if not needed:
        why = "shading off" if composite_mode else f"mode {params.mode} needs no gradient"
        return None, Stage("gradient", "skipped", 0.0, why)
    t0 = time.perf_counter()
    if exact:
        grad, status = _cached(volume, ("gradient", params.gradient, rkey),
                               lambda: _region_gradient(volume, start, stop, params.gradient))
        return grad, Stage("gradient", status, _ms(t0), f"{params.gradient} differences (shading on, exact normals)")
    codes, status = _cached(volume, ("normals", params.gradient, rkey, backend),
                            lambda: normals_stage.encode_region(volume, start, stop, params.gradient, backend))
    return codes, Stage("gradient", status, _ms(t0), f"{params.gradient} differences, quantised "
                        f"({normals_stage.CODES} directions, 256 lengths, 3 bytes per voxel)")


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def _leaf_stats(volume, data, rkey, backend):
    return _cached(volume, ("leafstats", backend, rkey, data.shape[3]), lambda: octree_stage.leaf_stats(data, backend))[0]


def prepare(volume: Volume, params: RenderParams, backend: str = "numba", region=None, geom=None) -> FramePlan:
    """Run the PPS stages the scene calls for on ``region`` (default: the whole volume)."""
    if geom is None:
        geom = make_geometry(volume.shape, params.view, volume.spacing, params.sampling)
    start, stop = whole_region(volume) if region is None else region
    start, stop = tuple(int(a) for a in start), tuple(int(b) for b in stop)
    whole = (start, stop) == whole_region(volume)
    sl = _slices(start, stop)
    rkey = (start, stop)
    step_ratio = 1.0 / params.sampling
    composite_mode = params.mode == "composite"
    lighting = params.lighting
    light = shade_stage.headlight(geom.R)
    pre_table = None
    if composite_mode and params.classification == "pre":
        pre_table = classify_stage.value_table(volume, resolve_tf(volume, params.tf), step_ratio, backend)
    # quantised normals where the warp can use them: post-classification, or pre-classified
    # integer scalars (classified per corner); float volumes shade the classified voxels
    exact = params.normals == "exact" or (params.classification == "pre" and pre_table is None)
    lut, lut_lo, lut_scale = None, 0.0, 1.0
    vtab, vbase, codes, stab = None, 0, None, None
    grey = True
    tree = None
    scalar = volume.data[sl][..., None]

    grad, gstage = _gradient_stage(volume, params, start, stop, rkey, composite_mode and params.shading,
                                   composite_mode, exact, backend)
    stages: list[Stage] = [gstage]
    if not exact:
        codes, grad = grad, None
    t0 = time.perf_counter()
    if not composite_mode:
        stages.append(Stage("classify", "skipped", 0.0, f"mode {params.mode} shows the raw scalar"))
        stages.append(Stage("shade", "skipped", 0.0, f"mode {params.mode} is unshaded"))
        data4 = scalar
        mode = MODE_CODES[params.mode]
        ert = 1.0
        if params.mode == "average" or params.octree == "off":
            why = "average visits every sample" if params.octree != "off" else "octree off"
            stages.append(Stage("octree", "skipped", 0.0, why))
        else:
            tree = octree_stage.minmax(_leaf_stats(volume, scalar, rkey, backend))
            stages.append(Stage("octree", "ran", _ms(t0), f"{params.mode}: leaps over leaves that cannot change the ray"))
    else:
        tf = resolve_tf(volume, params.tf)
        grey = tf.is_grey
        ert = float(params.ert)
        mode = MODE_OVER_PRE if params.classification == "pre" else MODE_OVER_POST
        lut, lut_lo, lut_scale = classify_stage.table(volume, tf, step_ratio)
        stats = None
        vt = pre_table if (codes is not None or not params.shading) else None
        if mode == MODE_OVER_PRE and vt is not None:
            vtab, vbase = vt
            data4 = scalar
            stages.append(Stage("classify", "ran", _ms(t0), f"pre-classification, tf {tf.name}: table of "
                                f"{len(vtab)} values, voxels classified per sample in the warp"))
            if params.shading:
                stab = normals_stage.shading_table(light, lighting, backend)
                stages.append(Stage("shade", "ran", _ms(t0), "per-frame table of the quantised normals; "
                                    "each corner shaded in the warp"))
            else:
                stages.append(Stage("shade", "skipped", 0.0, "shading off"))
            stats = _leaf_stats(volume, scalar, rkey, backend)
            tree_src, tkey = data4, ("pre-table", tf.key, float(step_ratio))
        elif mode == MODE_OVER_PRE:
            classified, cached = classify_stage.classify(volume, tf, step_ratio, backend, None if whole else rkey)
            stages.append(Stage("classify", "cached" if cached else "ran", _ms(t0), f"pre-classification, tf {tf.name}"))
            t0 = time.perf_counter()
            if params.shading:
                data4 = shade_stage.shade(classified, grad, light, lighting, backend)
                stages.append(Stage("shade", "ran", _ms(t0), "per voxel, headlight (exact normals)"))
            else:
                data4 = classified
                stages.append(Stage("shade", "skipped", 0.0, "shading off"))
            tree_src, tkey = classified, ("classified", tf.key, float(step_ratio))
        else:
            stages.append(Stage("classify", "ran", _ms(t0), f"post-classification table, tf {tf.name}; per sample in the warp"))
            t0 = time.perf_counter()
            if params.shading and codes is None:
                key = ("scalar+gradient", params.gradient, rkey)
                data4, _ = _cached(volume, key, lambda: np.concatenate(
                    [volume.data[sl].astype(np.float32)[..., None], grad], axis=-1))
                stages.append(Stage("shade", "ran", _ms(t0), "per sample inside the warp (post-classification)"))
            elif params.shading:
                data4 = scalar
                stages.append(Stage("shade", "ran", _ms(t0), "per sample inside the warp (post-classification), "
                                    "gradients rebuilt from the quantised codes"))
            else:
                data4 = scalar
                stages.append(Stage("shade", "skipped", 0.0, "shading off"))
            if data4.shape[3] == 1:
                stats = _leaf_stats(volume, scalar, rkey, backend)
            tree_src, tkey = data4, ("post", tf.key, float(step_ratio), params.shading, params.gradient)
        tree, stage = _octree(volume, params, tree_src, mode == MODE_OVER_PRE, lut, lut_lo, lut_scale,
                              tkey + (rkey, backend), backend, vtab, vbase, stats)
        if tree is not None and params.shading:
            # emptiness does not depend on the view; a shaded leaf is not constant
            tree = octree_stage.without_shortcut(tree)
        stages.append(stage)
    return FramePlan(
        geom, mode, FILTERS[params.filter], data4, start, lut, lut_lo, lut_scale,
        composite_mode and params.shading and (params.classification == "post" or stab is not None),
        light, lighting, ert, grey, tree, stages, vtab, vbase, codes, stab,
    )


def _octree(volume, params, src, pre, lut, lut_lo, lut_scale, key, backend, vtab=None, vbase=0, stats=None):
    if params.octree == "off":
        return None, Stage("octree", "skipped", 0.0, "octree off")
    key = ("octree", params.octree_threshold) + key
    t0 = time.perf_counter()
    tree = volume.cache.get(key)
    status = "cached"
    if tree is None:
        tree = octree_stage.build(src, params.octree_threshold, pre, lut, lut_lo, lut_scale, backend,
                                  vtab=vtab, vbase=vbase, stats=stats)
        tree.build_ms = (time.perf_counter() - t0) * 1e3
        volume.cache.put(key, tree)
        status = "ran"
    ms = (time.perf_counter() - t0) * 1e3
    frac = tree.empty_fraction
    detail = f"threshold {params.octree_threshold:g}/255, {100 * frac:.0f}% of leaves empty, built in {tree.build_ms:.1f} ms"
    if params.octree == "auto" and frac < octree_stage.MIN_EMPTY_FRACTION:
        return None, Stage("octree", "skipped", ms, f"cannot pay: {detail}")
    return tree, Stage("octree", status, ms, f"used: {detail}")


def render_plan(plan: FramePlan, lo=None, hi=None, backend: str = "numba", window=None):
    """The warp + composite of one prepared plan over the owned virtual box [lo, hi)."""
    return warp_composite(
        plan.data4, plan.geom, plan.mode, plan.filt, lo=lo, hi=hi, lut=plan.lut, lut_lo=plan.lut_lo,
        lut_scale=plan.lut_scale, shading=plan.shading_in_warp, light=plan.light,
        lighting=plan.lighting, ert=plan.ert, window=window, data_off=plan.data_off, tree=plan.tree,
        backend=backend, vtab=plan.vtab, vbase=plan.vbase, quant=plan.quant, stab=plan.stab,
    )


def warp_stage(plan: FramePlan, sub, ms: float, filter_name: str) -> Stage:
    if plan.mode in (MODE_OVER_PRE, MODE_OVER_POST):
        ert_note = f"early ray termination at alpha >= {plan.ert:g}"
    else:
        ert_note = "no early termination"
    leap = f", {sub.leapt} screen voxels leapt by the octree" if plan.tree is not None else ""
    return Stage("warp_composite", "ran", ms, f"{filter_name}, {sub.owned} samples{leap}, {ert_note}")


def coerce_inputs(volume, params: RenderParams | None, kw: dict) -> tuple[Volume, RenderParams]:
    """The (volume, params) of a render-like call: ``params`` fields may come as keywords,
    a bare array becomes a Volume."""
    if params is None:
        params = RenderParams(**kw)
    elif kw:
        params = replace(params, **kw)
    if not isinstance(volume, Volume):
        volume = Volume(np.asarray(volume))
    return volume, params


def render(volume: Volume, params: RenderParams | None = None, backend: str = "numba", **kw) -> RenderResult:
    """Render one frame.  ``params`` fields may also be given as keywords.

    Returns the float32 premultiplied RGBA image (rows = screen y, columns = screen x) and
    the stage record.  ``backend="numpy"`` runs the plain-numpy twins of every kernel.
    """
    volume, params = coerce_inputs(volume, params, kw)
    plan = prepare(volume, params, backend)
    clock = _Clock()
    sub = render_plan(plan, backend=backend)
    stages = plan.stages
    stages.append(warp_stage(plan, sub, clock.lap(), params.filter))
    st = volume.stats
    image = composite.finish(sub, plan.geom.image_shape, plan.mode, st["vmin"], st["vmax"])
    stages.append(Stage("finish", "ran", clock.lap(), "accumulators to RGBA"))
    return RenderResult(image, stages, plan.geom, sub.owned, sub.visited, plan.grey, plan.ert,
                        {"leapt": sub.leapt, "octree_used": plan.tree is not None})
