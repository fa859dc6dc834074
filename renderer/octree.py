"""Empty-space skipping (seed section 3.1): min-max leaves over the classified opacity.

Leaves are blocks of ``LEAF`` voxels of the (sub)volume a warp reads; a leaf's statistics
cover every voxel a sample inside it can touch (a one-voxel ghost on the high side).  A leaf
is **empty** when its largest opacity is <= ``threshold / 255`` (the threshold is on the
volume's 0-255 scale, as in the paper's Table 2).  The warp walks each ray leaf by leaf
(:mod:`renderer._kernels.raycast`), so the paper's hierarchy is not needed for the leaps:
a ray crosses a few dozen leaves where it takes hundreds of samples.  Homogeneous leaves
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
the render record.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ._kernels import octree as octree_kernel
from ._kernels import octree_ref, readonly
from ._kernels.raycast import LEAF_EMPTY, LEAF_HOMOGENEOUS, LEAF_SAMPLE
from . import threads

LEAF = 8  # a power of two: the kernel finds leaves by shifting
#: Below this fraction of empty leaves the skipping cannot pay for its per-sample check.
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
    covers (see :func:`_leaf_nodes`), so the warp looks it up instead of climbing the pyramid.
    """

    flag: np.ndarray
    hconst: np.ndarray
    leaf_min: np.ndarray
    leaf_max: np.ndarray
    leaf_alpha_max: np.ndarray
    leaf_size: int
    threshold: float
    build_ms: float = 0.0
    pyr_off: np.ndarray = None  # type: ignore[assignment]  # filled by __post_init__
    pyr_dims: np.ndarray = None  # type: ignore[assignment]
    pyr_min: np.ndarray = None  # type: ignore[assignment]
    pyr_max: np.ndarray = None  # type: ignore[assignment]
    leaf_node: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        """The node pyramid over the leaves (level l: nodes of 2**l leaves per axis), flat."""
        if self.pyr_off is not None:
            return
        levels = [(self.flag == LEAF_EMPTY, self.flag == LEAF_SAMPLE, self.leaf_min, self.leaf_max)]
        while levels[-1][0].size > 1:
            levels.append(tuple(_halve(a, pad, fn) for a, pad, fn in
                                zip(levels[-1], (True, True, np.inf, -np.inf), (np.all, np.all, np.min, np.max))))
        self.pyr_dims = np.array([lv[0].shape for lv in levels], dtype=np.int64)
        sizes = [lv[0].size for lv in levels]
        self.pyr_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.pyr_min = np.concatenate([lv[2].ravel() for lv in levels]).astype(np.float64)
        self.pyr_max = np.concatenate([lv[3].ravel() for lv in levels]).astype(np.float64)
        self.leaf_node = _leaf_nodes([lv[0] for lv in levels], [lv[1] for lv in levels])

    @property
    def leaf_shift(self) -> int:
        return int(self.leaf_size).bit_length() - 1

    @property
    def busy(self) -> np.ndarray:
        """bool [nbz, nby, nbx]: leaves that are sampled (not empty)."""
        return self.flag != LEAF_EMPTY

    @property
    def empty_fraction(self) -> float:
        return float((self.flag == LEAF_EMPTY).mean()) if self.flag.size else 0.0

    def nonempty_voxels(self, shape_zyx) -> int:
        """Voxels in non-empty leaves (the cost estimate used for load balancing)."""
        nb = self.flag.shape
        sizes = [np.minimum(LEAF, n - np.arange(k) * LEAF) for n, k in zip(shape_zyx, nb)]
        vox = sizes[0][:, None, None] * sizes[1][None, :, None] * sizes[2][None, None, :]
        return int((vox * self.busy).sum())


def _leaf_nodes(empty: list[np.ndarray], busy: list[np.ndarray]) -> np.ndarray:
    """int8 [nbz, nby, nbx] per leaf, from the pyramid's per-level ``empty`` / ``busy`` flags
    (level l: nodes of 2**l leaves per axis): ``-1 - l`` for an empty leaf whose largest
    all-empty node is at level l (a composite ray leaps over that node), else the level of the
    largest node around it all of whose leaves are sampled (0 for a leaf that is not, i.e. a
    homogeneous one): a composite ray samples to that node's exit.  Both properties are
    nested (a node is all-empty only if its children are), so counting levels is enough.
    """
    idx = np.ix_(*(np.arange(n) for n in empty[0].shape))
    n_empty = np.zeros(empty[0].shape, np.int16)
    n_busy = np.zeros(empty[0].shape, np.int16)
    for lev, (e, b) in enumerate(zip(empty, busy)):
        up = tuple(i >> lev for i in idx)
        n_empty += e[up]
        n_busy += b[up]
    return np.where(n_empty > 0, -n_empty, np.maximum(n_busy - 1, 0)).astype(np.int8)


def _halve(a: np.ndarray, pad, fn) -> np.ndarray:
    """One pyramid level up: ``fn`` over 2x2x2 blocks (outside the grid counts as ``pad``)."""
    pz, py, px = (-(-n // 2) * 2 for n in a.shape)
    padded = np.full((pz, py, px), pad, dtype=a.dtype)
    padded[: a.shape[0], : a.shape[1], : a.shape[2]] = a
    return fn(padded.reshape(pz // 2, 2, py // 2, 2, px // 2, 2), axis=(1, 3, 5))


def _range_max_table(values: np.ndarray) -> list[np.ndarray]:
    """Sparse table for O(1) range maxima over a 1-D array."""
    levels = [values.astype(np.float64)]
    k = 1
    while 2 * k <= len(values):
        prev = levels[-1]
        levels.append(np.maximum(prev[:-k], prev[k:]))
        k *= 2
    return levels


def _range_max(levels, i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
    """max(values[i0..i1]) elementwise (inclusive), i0 <= i1."""
    length = i1 - i0 + 1
    j = np.floor(np.log2(length)).astype(np.int64)
    out = np.empty(i0.shape, dtype=np.float64)
    for lvl in np.unique(j):
        m = j == lvl
        t = levels[lvl]
        out[m] = np.maximum(t[i0[m]], t[i1[m] - (1 << lvl) + 1])
    return out


def leaf_stats(data4: np.ndarray, backend: str = "numba") -> tuple[np.ndarray, np.ndarray]:
    """(mins, maxs) float64 [nbz, nby, nbx, C] of every leaf's read footprint of ``data4``
    [nz, ny, nx, C] (TF-independent for scalar data, so the pipeline caches it per region)."""
    nz, ny, nx, ch = data4.shape
    nb = (-(-nz // LEAF), -(-ny // LEAF), -(-nx // LEAF))
    mins = np.empty((*nb, ch), dtype=np.float64)
    maxs = np.empty_like(mins)
    threads.run(backend, octree_kernel.leaf_minmax, octree_ref.leaf_minmax, (readonly(data4), LEAF, mins, maxs))
    return mins, maxs


def build(data4: np.ndarray, threshold: float, pre: bool, lut=None, lut_lo=0.0, lut_scale=1.0,
          backend: str = "numba", vtab=None, vbase: int = 0, stats=None) -> Octree:
    """Leaf flags over ``data4`` [nz, ny, nx, C]: classified RGBA (``pre``, C = 4), integer
    scalars classified per corner through ``vtab`` (``pre``, C = 1), or scalar [+ gradient]
    (post-classification, through ``lut``).  ``stats``: :func:`leaf_stats` of ``data4``."""
    if not 0.0 <= threshold <= 255.0:
        raise ValueError(f"octree_threshold must be in [0, 255], got {threshold!r}")
    mins, maxs = leaf_stats(data4, backend) if stats is None else stats
    ch = mins.shape[-1]
    hconst = np.zeros(mins.shape[:3] + (4,), dtype=np.float32)
    if pre and ch == 4:
        amax = maxs[..., 3]
        homog = (mins == maxs).all(axis=-1)
        hconst[...] = mins
    elif pre:
        i0 = mins[..., 0].astype(np.int64) - vbase
        i1 = maxs[..., 0].astype(np.int64) - vbase
        amax = _range_max(_range_max_table(vtab[:, 3]), i0.ravel(), i1.ravel()).reshape(i0.shape)
        homog = i0 == i1
        hconst[...] = vtab[i0]
    else:
        k = lut.shape[0]
        i0 = np.clip(np.floor((mins[..., 0] - lut_lo) * lut_scale), 0, k - 1).astype(np.int64)
        i1 = np.clip(np.ceil((maxs[..., 0] - lut_lo) * lut_scale), 0, k - 1).astype(np.int64)
        amax = _range_max(_range_max_table(lut[:, 3]), i0.ravel(), i1.ravel()).reshape(i0.shape)
        homog = (mins == maxs).all(axis=-1)
        hconst[..., :ch] = mins
    empty = amax <= threshold / 255.0
    flag = np.where(empty, LEAF_EMPTY, np.where(homog, LEAF_HOMOGENEOUS, LEAF_SAMPLE)).astype(np.uint8)
    return Octree(flag, hconst, mins[..., 0].copy(), maxs[..., 0].copy(), amax, LEAF, float(threshold))


def minmax(stats) -> Octree:
    """Leaves for the MIP / MinIP leaps: every leaf sampled, scalar range from ``stats``."""
    mins, maxs = stats
    nb = mins.shape[:3]
    return Octree(np.zeros(nb, np.uint8), np.zeros(nb + (4,), np.float32), mins[..., 0].copy(),
                  maxs[..., 0].copy(), np.zeros(nb), LEAF, 0.0)


def without_shortcut(tree: Octree) -> Octree:
    """The same leaves with the homogeneous shortcut off (a shaded leaf is not constant);
    built once per tree and kept on it, since the tree is cached and shading asks per frame."""
    plain = tree.__dict__.get("_plain")
    if plain is None:
        flag = np.where(tree.flag == LEAF_HOMOGENEOUS, LEAF_SAMPLE, tree.flag).astype(np.uint8)
        plain = replace(tree, flag=flag, pyr_off=None)  # pyramid rebuilt: more leaves are plain
        tree.__dict__["_plain"] = plain
    return plain


def disabled() -> Octree:
    """Placeholder arrays for a warp without the tree."""
    z = np.zeros((1, 1, 1))
    return Octree(np.zeros((1, 1, 1), np.uint8), np.zeros((1, 1, 1, 4), np.float32), z, z, z, LEAF, 0.0)

