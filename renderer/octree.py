"""Empty-space skipping (seed section 3.1): min-max leaves over the classified opacity.

Leaves are blocks of ``leaf_size(shape, composite)`` voxels per edge of the (sub)volume a
warp reads (4 for composite frames of small volumes, else 8); a leaf's statistics
cover every voxel a sample inside it can touch (a one-voxel ghost on the high side).  A leaf
is **empty** when its largest opacity is <= ``threshold / 255`` (the threshold is on the
volume's 0-255 scale, as in the paper's Table 2).  The warp walks each ray leaf by leaf
(:mod:`renderer._kernels.raycast`), so the paper's hierarchy is not needed for the leaps:
a ray crosses a few dozen leaves where it takes hundreds of samples.  A pyramid of nodes
over the leaves lets a ray leap over a whole all-empty node; on the large volumes' leaves an
empty leaf also knows its Chebyshev distance to the nearest non-empty one, so a ray can leap
out of the cube of empty leaves around it where that reaches farther.  Homogeneous leaves
(every channel constant) yield their constant without per-voxel reconstruction.

Exactness: at threshold 0 an empty leaf holds only opacity 0, so every skipped sample would
have added exactly 0.0 to the accumulators: skipping is bit-identical.  The homogeneous
shortcut returns the constant c where trilinear interpolation computes
c(1-f) + cf, which can differ from c in the last bit: images agree within 1e-6, not bit for bit.

Opacity bound of a leaf: pre-classified RGBA, the largest classified alpha; integer scalars
classified per corner, the largest table alpha over the integer values in the leaf's
[min, max]; post-classification, the table's largest alpha over the nodes spanning
[min, max] (trilinear samples never leave it).  MIP / MinIP use the scalar range itself.

The scalar statistics are TF-independent and cached per volume region; the flags are
cached per (region, transfer function, step, threshold); the build time is its own stage in
the render record.  Everything the warp reads besides the flags and the per-leaf values
follows from the flags alone, so a new TF whose flags come out as the region's previous
tree's shares that tree's structure (:meth:`Octree.relabelled`).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass, replace

import numpy as np

from ._kernels import octree as octree_kernel
from ._kernels import octree_ref, readonly
from ._kernels.raycast import LEAF_EMPTY, LEAF_HOMOGENEOUS, LEAF_SAMPLE
from . import threads

LEAF = 8  # leaf edge (a power of two: the kernel finds leaves by shifting) ...
SMALL_LEAF = 4  # ... and for composite frames of (sub)volumes of at most SMALL_VOXELS voxels
SMALL_VOXELS = 1 << 22
#: Below this fraction of leaves that a ray can skip (empty) or take as a constant
#: (homogeneous, in frames that use the shortcut) the tree is not worth building.  Its walk
#: costs little where it saves nothing (dense TF, 256^3 with noise: 1.004x the frame without
#: it; docs/performance.md, fifteenth round).
MIN_EMPTY_FRACTION = 0.10
OCTREE_MODES = ("auto", "on", "off")


@dataclass
class Octree:
    """Per-leaf flags and statistics that the warp kernel reads.

    ``flag`` uint8 [nbz, nby, nbx]: LEAF_SAMPLE, LEAF_EMPTY or LEAF_HOMOGENEOUS;
    ``hconst`` float32 [nbz, nby, nbx, 4]: a homogeneous leaf's sample (the data's channels,
    or the 4 classified ones when integer scalars are classified per corner);
    ``leaf_min``/``leaf_max`` float64 [nbz, nby, nbx]: the scalar range (MIP / MinIP leaps);
    ``leaf_alpha_max``: the largest opacity a sample in the leaf can have;
    ``leaf_node`` int8 [nbz, nby, nbx]: the node a composite ray's run starting in the leaf
    covers (see :func:`renderer._kernels.octree.leaf_levels`), so the warp looks it up
    instead of climbing the pyramid;
    ``leaf_dist`` int8 [nbz, nby, nbx]: with ``distances``, an empty leaf's Chebyshev distance
    to the nearest leaf that is not empty (:func:`_empty_distance`), else 0: the warp's leap
    out of the cube of empty leaves around it;
    ``leaf_box`` int64 [6]: the leaf indices (x0, x1, y0, y1, z0, z1) of the box around every
    leaf that is not empty (x1 < x0 when all are empty): composite rays start and end there.
    """

    flag: np.ndarray
    hconst: np.ndarray
    leaf_min: np.ndarray
    leaf_max: np.ndarray
    leaf_alpha_max: np.ndarray
    leaf_size: int
    threshold: float
    build_ms: float = 0.0
    reused: bool = False  # the structure is an earlier tree's (:meth:`relabelled`)
    pyr_off: np.ndarray = None  # type: ignore[assignment]  # filled by __post_init__
    pyr_dims: np.ndarray = None  # type: ignore[assignment]
    pyr_min: np.ndarray = None  # type: ignore[assignment]
    pyr_max: np.ndarray = None  # type: ignore[assignment]
    leaf_node: np.ndarray = None  # type: ignore[assignment]
    leaf_dist: np.ndarray = None  # type: ignore[assignment]
    leaf_box: np.ndarray = None  # type: ignore[assignment]
    ranges: bool = True
    distances: bool = False
    backend: str = "numba"

    def __post_init__(self) -> None:
        """The node pyramid over the leaves (level l: nodes of 2**l leaves per axis), flat;
        the scalar ranges per node only for ``ranges`` (the MIP / MinIP leaps: composite rays
        never read them, so a composite tree skips their cost on every TF change)."""
        if self.pyr_off is not None:
            return
        dims = [self.flag.shape]
        while int(np.prod(dims[-1])) > 1:
            dims.append(tuple(-(-n // 2) for n in dims[-1]))
        self.pyr_dims = np.array(dims, dtype=np.int64)
        sizes = np.prod(self.pyr_dims, axis=1)
        self.pyr_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.leaf_node = np.empty(self.flag.shape, np.int8)
        kern = octree_kernel if self.backend == "numba" else octree_ref
        total = int(sizes.sum())
        kern.leaf_levels(self.flag, self.pyr_dims, self.pyr_off, np.empty(total, np.uint8), np.empty(total, np.int32),
                         self.leaf_node)
        if self.ranges:
            lo, hi = [self.leaf_min], [self.leaf_max]
            for _ in range(1, len(dims)):
                lo.append(octree_ref.halve(lo[-1], np.inf, np.minimum))
                hi.append(octree_ref.halve(hi[-1], -np.inf, np.maximum))
            self.pyr_min = np.concatenate([a.ravel() for a in lo]).astype(np.float64)
            self.pyr_max = np.concatenate([a.ravel() for a in hi]).astype(np.float64)
        else:
            self.pyr_min = self.pyr_max = np.zeros(1)
        empty = self.flag == LEAF_EMPTY
        if self.leaf_dist is None:
            self.leaf_dist = _empty_distance(empty) if self.distances else np.zeros(empty.shape, np.int8)
        self.leaf_box = _busy_box(~empty)

    def relabelled(self, hconst, leaf_min, leaf_max, leaf_alpha_max, threshold: float) -> "Octree":
        """These leaves with another TF's per-leaf values (arrays shaped as the fields of those
        names) and the same flags.  Everything else (the pyramid, ``leaf_node``, ``leaf_dist``,
        ``leaf_box``, the shell, the empty fraction, the shaded frames' variants' structure) is a
        function of the flags alone, so it is shared instead of rebuilt: a TF edit that keeps
        every leaf's flag (one that keeps which values are transparent, e.g. a colour or
        opacity change above zero) costs the flags and no structure."""
        t = replace(self, hconst=hconst, leaf_min=leaf_min, leaf_max=leaf_max, leaf_alpha_max=leaf_alpha_max,
                    threshold=threshold, build_ms=0.0, reused=True)
        for name in ("shell", "empty_fraction", "homogeneous_fraction"):
            if name in self.__dict__:
                t.__dict__[name] = self.__dict__[name]
        shaded = self.__dict__.get("_shaded")
        if shaded:
            t.__dict__["_shaded"] = {k: v.relabelled(hconst, leaf_min, leaf_max, leaf_alpha_max, threshold)
                                     for k, v in shaded.items()}
        return t

    @property
    def leaf_shift(self) -> int:
        return int(self.leaf_size).bit_length() - 1

    @property
    def busy(self) -> np.ndarray:
        """bool [nbz, nby, nbx]: leaves that are sampled (not empty)."""
        return self.flag != LEAF_EMPTY

    @functools.cached_property
    def shell(self) -> np.ndarray:
        """int64 [K, 3]: (x, y, z) leaf indices of the busy leaves on the surface of the busy
        region (a face on the grid's side or next to an empty leaf).  A ray enters and leaves
        the busy leaves through these, so the warp's screen tiles need only them
        (:mod:`renderer._kernels.tiles`); once per tree."""
        out = np.empty((self.flag.size, 3), np.int64)
        k = (octree_kernel if self.backend == "numba" else octree_ref).shell(self.flag, out)
        return out[:k]

    @functools.cached_property
    def empty_fraction(self) -> float:
        """The fraction of leaves that are empty (once per tree: the flags do not change)."""
        return float((self.flag == LEAF_EMPTY).mean()) if self.flag.size else 0.0

    @functools.cached_property
    def homogeneous_fraction(self) -> float:
        """The fraction of leaves that are homogeneous: their samples are one constant, read
        instead of reconstructed (a shaded frame's tree keeps fewer: :func:`shaded_leaves`)."""
        return float((self.flag == LEAF_HOMOGENEOUS).mean()) if self.flag.size else 0.0

    def nonempty_voxels(self, shape_zyx) -> int:
        """Voxels in non-empty leaves (the cost estimate used for load balancing)."""
        nb = self.flag.shape
        leaf = self.leaf_size
        sizes = [np.minimum(leaf, n - np.arange(k) * leaf) for n, k in zip(shape_zyx, nb)]
        vox = sizes[0][:, None, None] * sizes[1][None, :, None] * sizes[2][None, None, :]
        return int((vox * self.busy).sum())


def _empty_distance(empty: np.ndarray) -> np.ndarray:
    """int8 per leaf: for an empty leaf the Chebyshev distance d (in leaves) to the nearest
    leaf that is not empty, so the (2d - 1)^3 leaves around it are all empty; 127 where
    there is none within 126; 0 for the leaves that are not empty.  The non-empty leaves
    are grown by one leaf in every direction per step (a separable 3x3x3 dilation), and a
    leaf reached at step d is at distance d."""
    dist = np.zeros(empty.shape, np.int8)
    reach = ~empty
    dist[empty] = 127
    for d in range(1, 127):
        if reach.all():
            break
        grown = reach
        for axis in range(3):
            g = grown.copy()
            lo, hi = [slice(None)] * 3, [slice(None)] * 3
            lo[axis], hi[axis] = slice(1, None), slice(None, -1)
            g[tuple(lo)] |= grown[tuple(hi)]
            g[tuple(hi)] |= grown[tuple(lo)]
            grown = g
        dist[grown & ~reach] = d
        reach = grown
    return dist


def leaf_size(shape_zyx, composite: bool = True) -> int:
    """Leaf edge for a (sub)volume of this shape.  Finer leaves skip more of the empty space
    around thin structures, but every ray then runs through more leaves, each with its own
    bookkeeping: on the built-in head (1.4 M voxels) 4 renders the composite frames faster
    than 8 and MIP slower; on the 256^3 phantom and the 512^2 x 250 CT 8 is the fastest
    (docs/performance.md, sixth round)."""
    return SMALL_LEAF if composite and int(np.prod(shape_zyx)) <= SMALL_VOXELS else LEAF


def leaf_stats(data4: np.ndarray, backend: str = "numba", leaf: int = LEAF) -> tuple[np.ndarray, np.ndarray]:
    """(mins, maxs) float64 [nbz, nby, nbx, C] of every leaf (edge ``leaf``) of ``data4``
    [nz, ny, nx, C], over its read footprint (TF-independent for scalar data, so the pipeline
    caches it per region and leaf edge)."""
    nz, ny, nx, ch = data4.shape
    nb = (-(-nz // leaf), -(-ny // leaf), -(-nx // leaf))
    mins = np.empty((*nb, ch), dtype=np.float64)
    maxs = np.empty_like(mins)
    threads.run(backend, octree_kernel.leaf_minmax, octree_ref.leaf_minmax, (readonly(data4), leaf, mins, maxs))
    return mins, maxs


def build(data4: np.ndarray, threshold: float, pre: bool, lut=None, lut_lo=0.0, lut_scale=1.0,
          backend: str = "numba", vtab=None, vbase: int = 0, stats=None, like: Octree | None = None) -> Octree:
    """Leaf flags over ``data4`` [nz, ny, nx, C]: classified RGBA (``pre``, C = 4), integer
    scalars classified per corner through ``vtab`` (``pre``, C = 1), or scalar [+ gradient]
    (post-classification, through ``lut``).  ``stats``: :func:`leaf_stats` of ``data4``.
    ``like``: an earlier tree (of another TF) whose structure is reused if the new flags are
    its flags (:meth:`Octree.relabelled`)."""
    if not 0.0 <= threshold <= 255.0:
        raise ValueError(f"octree_threshold must be in [0, 255], got {threshold!r}")
    leaf = leaf_size(data4.shape[:3])
    limit = threshold / 255.0
    mins, maxs = leaf_stats(data4, backend, leaf) if stats is None else stats
    _check_leaves(mins, data4.shape[:3], leaf)
    ch = mins.shape[-1]
    if pre and ch == 4:
        amax = maxs[..., 3]
        homog = (mins == maxs).all(axis=-1)
        hconst = mins.astype(np.float32)
    elif pre:
        nb = mins.shape[:3]
        flag, amax, hconst = np.empty(nb, np.uint8), np.empty(nb), np.empty(nb + (4,), np.float32)
        (octree_kernel if backend == "numba" else octree_ref).table_leaves(
            mins, maxs, vtab, int(vbase), octree_ref.range_max_table(vtab[:, 3]), octree_ref.log2_table(vtab.shape[0]),
            limit, flag, amax, hconst)
        return _tree(flag, hconst, mins, maxs, amax, leaf, threshold, backend, like)
    else:
        k = lut.shape[0]
        i0 = np.clip(np.floor((mins[..., 0] - lut_lo) * lut_scale), 0, k - 1).astype(np.int64)
        i1 = np.clip(np.ceil((maxs[..., 0] - lut_lo) * lut_scale), 0, k - 1).astype(np.int64)
        amax = octree_ref.range_max(octree_ref.range_max_table(lut[:, 3]), octree_ref.log2_table(k), i0, i1)
        homog = (mins == maxs).all(axis=-1)
        hconst = np.zeros(mins.shape[:3] + (4,), dtype=np.float32)
        hconst[..., :ch] = mins
    return _tree(octree_ref.leaf_flags(amax, limit, homog), hconst, mins, maxs, amax, leaf, threshold, backend, like)


def _tree(flag, hconst, mins, maxs, amax, leaf, threshold, backend, like=None) -> Octree:
    """A composite tree: no scalar ranges per node; the distance leaps paid on the large
    volumes' leaves (edge 8) and not on the small ones' (docs/performance.md, seventh round).
    With ``like`` (a composite tree) of the same leaf edge (so the same distances), backend
    and flags (``np.array_equal``: also the same grid): ``like`` relabelled."""
    lo, hi = _scalar_range(mins), _scalar_range(maxs)
    if (like is not None and not like.ranges and like.leaf_size == leaf and like.backend == backend
            and np.array_equal(like.flag, flag)):
        return like.relabelled(hconst, lo, hi, amax, float(threshold))
    return Octree(flag, hconst, lo, hi, amax, leaf, float(threshold), ranges=False, distances=leaf == LEAF,
                  backend=backend)


def _scalar_range(stats: np.ndarray) -> np.ndarray:
    """Channel 0 of leaf statistics [nbz, nby, nbx, C] as a C-contiguous float64 array: for
    scalar data (C = 1) a read-only view of the statistics, which are cached per region and
    shared by every TF's tree (no copy per TF change), else a copy."""
    return readonly(np.ascontiguousarray(stats[..., 0]))


def _check_leaves(mins: np.ndarray, shape_zyx, leaf: int) -> None:
    """Statistics ``mins`` [nbz, nby, nbx, C] must be those of leaves of edge ``leaf``."""
    nb = tuple(-(-int(n) // leaf) for n in shape_zyx)
    if mins.shape[:3] != nb:
        raise ValueError(f"leaf statistics of shape {mins.shape[:3]} do not cover a volume of {tuple(shape_zyx)}"
                         f" in leaves of {leaf}")


def minmax(stats, shape_zyx, backend: str = "numba") -> Octree:
    """Leaves for the MIP / MinIP leaps over a (sub)volume of ``shape_zyx``: every leaf
    sampled, scalar range from ``stats`` (its :func:`leaf_stats` with the edge
    ``leaf_size(shape_zyx, composite=False)``)."""
    mins, maxs = stats
    leaf = leaf_size(shape_zyx, composite=False)
    _check_leaves(mins, shape_zyx, leaf)
    nb = mins.shape[:3]
    return Octree(np.zeros(nb, np.uint8), np.zeros(nb + (4,), np.float32), _scalar_range(mins),
                  _scalar_range(maxs), np.zeros(nb), leaf, 0.0, backend=backend)


def without_shortcut(tree: Octree) -> Octree:
    """The same leaves with the homogeneous shortcut off (:func:`shaded_leaves` where no leaf
    is flat)."""
    return shaded_leaves(tree, None, "plain")


def flat_leaves(codes: np.ndarray, flat: int, shape_nb, leaf: int, backend: str = "numba") -> np.ndarray:
    """bool [nbz, nby, nbx]: leaves (edge ``leaf``, grid ``shape_nb``) whose read footprint
    has the vanishing gradient's code ``flat`` only (``codes`` [nz, ny, nx], the quantised
    normals: uint16 direction codes or uint32 packed gradients): every corner a sample there
    reads shades alike, to ka + kd and no highlight, in any view."""
    out = np.empty(tuple(shape_nb), bool)
    (octree_kernel if backend == "numba" else octree_ref).flat_leaves(readonly(codes), leaf, flat, out)
    return out


def shaded_leaves(tree: Octree, flat: np.ndarray | None, key) -> Octree:
    """The leaves of a shaded frame.  A homogeneous leaf is one constant there only if its
    normals are too: it stays homogeneous where ``flat`` (:func:`flat_leaves`; None: nowhere)
    and is sampled elsewhere.  The constants are the tree's own (post-classification: the
    warp shades their zero gradient); pre-classified frames put their shaded ones in with
    :func:`with_constants`.  Built once per ``key`` and kept on the tree (the tree is cached,
    and shading asks per frame); a TF edit that keeps the flags keeps its structure
    (:meth:`Octree.relabelled`)."""
    kept = tree.__dict__.setdefault("_shaded", {})
    if key not in kept:
        drop = tree.flag == LEAF_HOMOGENEOUS
        if flat is not None:
            drop &= ~flat
        flag = np.where(drop, LEAF_SAMPLE, tree.flag).astype(np.uint8)
        kept[key] = replace(tree, flag=flag, pyr_off=None)  # pyramid rebuilt for the new flags
    return kept[key]


def with_constants(tree: Octree, key, make) -> Octree:
    """``tree`` with the homogeneous leaves' constants ``make()`` (float32 [nbz, nby, nbx, 4]),
    built once per ``key`` and kept on the tree; the structure is shared."""
    kept = tree.__dict__.setdefault("_constants", {})
    if key not in kept:
        kept[key] = tree.relabelled(make(), tree.leaf_min, tree.leaf_max, tree.leaf_alpha_max, tree.threshold)
    return kept[key]


def _busy_box(busy: np.ndarray) -> np.ndarray:
    """int64 [6]: (x0, x1, y0, y1, z0, z1), the inclusive leaf-index bounds of the True
    leaves of ``busy`` [nbz, nby, nbx]; (0, -1) * 3 when there are none."""
    box = np.array([0, -1, 0, -1, 0, -1], dtype=np.int64)
    for i, axes in enumerate(((0, 1), (0, 2), (1, 2))):  # x, y, z
        idx = np.flatnonzero(busy.any(axis=axes))
        if idx.size:
            box[2 * i], box[2 * i + 1] = idx[0], idx[-1]
    return box


def disabled() -> Octree:
    """Placeholder arrays for a warp without the tree."""
    z = np.zeros((1, 1, 1))
    return Octree(np.zeros((1, 1, 1), np.uint8), np.zeros((1, 1, 1, 4), np.float32), z, z, z, LEAF, 0.0)

