"""Empty-space skipping (seed section 3.1): a min-max octree over the classified opacity.

Leaves are blocks of ``LEAF`` voxels of the (sub)volume a warp reads; a leaf's statistics
cover every voxel a sample inside it can touch (a one-voxel ghost on the high side).  A leaf
is **empty** when its largest opacity is <= ``threshold / 255`` (the threshold is on the
volume's 0-255 scale, as in the paper's Table 2); a node is empty when all eight children
are.  Homogeneous leaves (every channel constant) yield their constant without per-voxel
reconstruction.

Exactness: at threshold 0 an empty leaf holds only opacity 0, so every skipped sample would
have added exactly 0.0 to the accumulators: skipping is bit-identical.  The homogeneous
shortcut returns the constant c where trilinear interpolation computes
c(1-f) + cf, which can differ from c in the last bit: images agree within 1e-6, not bit for bit.

Pre-classification: opacity is the classified alpha channel.  Post-classification: a leaf's
largest opacity is the table's largest alpha over the leaf's scalar range [min, max]
(trilinear samples never leave it).

The tree is cached per (volume region, transfer function, step, threshold) and rebuilt only
when one of those changes; its build time is its own stage in the render record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._kernels import octree as octree_kernel
from ._kernels import octree_ref

LEAF = 8  # a power of two: the kernel finds leaves by shifting
#: Below this fraction of empty leaves the skipping cannot pay for its per-sample check.
MIN_EMPTY_FRACTION = 0.10
OCTREE_MODES = ("auto", "on", "off")


@dataclass
class Octree:
    empty: np.ndarray  # uint8, all levels concatenated (C order per level)
    offsets: np.ndarray  # int64 [L]
    dims: np.ndarray  # int64 [L, 3] (z, y, x)
    leaf_size: int
    homog: np.ndarray  # uint8 [nbz, nby, nbx]
    hconst: np.ndarray  # float32 [nbz, nby, nbx, C]
    leaf_alpha_max: np.ndarray  # float64 [nbz, nby, nbx]
    threshold: float
    build_ms: float = 0.0

    @property
    def empty_fraction(self) -> float:
        n = int(np.prod(self.dims[0]))
        return float(self.empty[:n].mean()) if n else 0.0

    def nonempty_voxels(self, shape_zyx) -> int:
        """Voxels in non-empty leaves (the cost estimate used for load balancing)."""
        nb = self.dims[0]
        lv = self.empty[: int(np.prod(nb))].reshape(nb)
        sizes = [np.minimum(LEAF, n - np.arange(k) * LEAF) for n, k in zip(shape_zyx, nb)]
        vox = sizes[0][:, None, None] * sizes[1][None, :, None] * sizes[2][None, None, :]
        return int((vox * (lv == 0)).sum())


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


def build(data4: np.ndarray, threshold: float, pre: bool, lut=None, lut_lo=0.0, lut_scale=1.0,
          backend: str = "numba") -> Octree:
    """Build the tree over ``data4`` [nz, ny, nx, C] (classified RGBA, or scalar [+ gradient])."""
    if not 0.0 <= threshold <= 255.0:
        raise ValueError(f"octree_threshold must be in [0, 255], got {threshold!r}")
    nz, ny, nx, ch = data4.shape
    nb = np.array([-(-nz // LEAF), -(-ny // LEAF), -(-nx // LEAF)], dtype=np.int64)
    mins = np.empty((*nb, ch), dtype=np.float64)
    maxs = np.empty_like(mins)
    (octree_kernel if backend == "numba" else octree_ref).leaf_minmax(data4, LEAF, mins, maxs)
    if pre:
        amax = maxs[..., 3]
    else:
        k = lut.shape[0]
        i0 = np.clip(np.floor((mins[..., 0] - lut_lo) * lut_scale), 0, k - 1).astype(np.int64)
        i1 = np.clip(np.ceil((maxs[..., 0] - lut_lo) * lut_scale), 0, k - 1).astype(np.int64)
        amax = _range_max(_range_max_table(lut[:, 3]), i0.ravel(), i1.ravel()).reshape(i0.shape)
    leaf_empty = amax <= threshold / 255.0
    levels = [leaf_empty]
    while levels[-1].size > 1:
        cur = levels[-1]
        pz, py, px = (-(-s // 2) * 2 for s in cur.shape)
        padded = np.ones((pz, py, px), dtype=bool)  # outside the grid counts as empty
        padded[: cur.shape[0], : cur.shape[1], : cur.shape[2]] = cur
        levels.append(padded.reshape(pz // 2, 2, py // 2, 2, px // 2, 2).all(axis=(1, 3, 5)))
    dims = np.array([lv.shape for lv in levels], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum([lv.size for lv in levels])[:-1]]).astype(np.int64)
    empty = np.concatenate([lv.ravel() for lv in levels]).astype(np.uint8)
    homog = (mins == maxs).all(axis=-1).astype(np.uint8)
    hconst = np.ascontiguousarray(mins.astype(np.float32))
    return Octree(empty, offsets, dims, LEAF, homog, hconst, amax, float(threshold))


def disabled(ch: int) -> Octree:
    """Placeholder arrays for a warp without the tree."""
    z3 = np.zeros((1, 1, 1), np.uint8)
    return Octree(np.zeros(1, np.uint8), np.zeros(1, np.int64), np.ones((1, 3), np.int64), LEAF,
                  z3, np.zeros((1, 1, 1, ch), np.float32), np.zeros((1, 1, 1)), 0.0)
