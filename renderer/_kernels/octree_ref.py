"""Plain-numpy twins of :mod:`renderer._kernels.octree`: ``leaf_minmax`` (separable block
min/max), ``table_leaves``, ``leaf_levels`` and ``shell`` (the same arrays, whole-array
operations); and the numpy pieces the octree build shares with them (the sparse table of
range maxima, the leaf flags, the pyramid's halving)."""

from __future__ import annotations

import functools

import numpy as np

from .raycast import LEAF_EMPTY, LEAF_HOMOGENEOUS, LEAF_SAMPLE


def _block_reduce(a, axis, bsize, nb, fn):
    """fn over [bB, (b+1)B] inclusive along ``axis`` (edge-padded), for b < nb."""
    n = a.shape[axis]
    need = nb * bsize + 1
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, max(0, need - n))
    ap = np.pad(a, pad, mode="edge")
    body = np.take(ap, np.arange(nb * bsize), axis=axis)
    shp = list(body.shape)
    shp[axis : axis + 1] = [nb, bsize]
    blk = fn(body.reshape(shp), axis=axis + 1)
    nxt = np.take(ap, np.arange(1, nb + 1) * bsize, axis=axis)
    return fn(np.stack([blk, nxt]), axis=0)


def leaf_minmax(data, bsize, mins, maxs):
    nb = mins.shape[:3]
    lo, hi = data.astype(np.float64), data.astype(np.float64)
    for axis in range(3):
        lo = _block_reduce(lo, axis, bsize, nb[axis], np.min)
        hi = _block_reduce(hi, axis, bsize, nb[axis], np.max)
    mins[...] = lo
    maxs[...] = hi


def range_max_table(values: np.ndarray) -> np.ndarray:
    """Sparse table for O(1) range maxima over a 1-D array: float64 [levels, len(values)],
    row l the maxima of the runs values[i : i + 2**l] (the row's tail past the last full run
    is -inf and never read)."""
    n = len(values)
    table = np.full((max(1, n.bit_length()), n), -np.inf)
    table[0] = values
    k = 1
    while 2 * k <= n:
        lvl = k.bit_length()
        table[lvl, : n - 2 * k + 1] = np.maximum(table[lvl - 1, : n - 2 * k + 1], table[lvl - 1, k: n - k + 1])
        k *= 2
    return table


@functools.lru_cache(maxsize=8)
def log2_table(n: int) -> np.ndarray:
    """int64 [n + 1]: floor(log2(k)) at k >= 1 (0 at k = 0), read-only (cached per n)."""
    log2 = np.zeros(n + 1, np.int64)
    log2[1:] = np.floor(np.log2(np.arange(1, n + 1)))
    log2.flags.writeable = False
    return log2


def range_max(table: np.ndarray, log2: np.ndarray, i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
    """max(values[i0..i1]) elementwise (inclusive), i0 <= i1, from :func:`range_max_table`:
    the larger of the two runs of 2**j values that start at i0 and end at i1 (j =
    ``log2[length]``, :func:`log2_table`; both runs read from the flat table in one gather
    each)."""
    n = table.shape[1]
    j = log2[i1 - i0 + 1]
    flat = table.ravel()
    return np.maximum(flat[j * n + i0], flat[j * n + i1 - np.left_shift(1, j) + 1])


def leaf_flags(amax: np.ndarray, limit: float, homog: np.ndarray) -> np.ndarray:
    """uint8 flags: LEAF_EMPTY where the largest opacity ``amax`` <= ``limit``, else
    LEAF_HOMOGENEOUS where ``homog``, else LEAF_SAMPLE."""
    return np.where(amax <= limit, LEAF_EMPTY, np.where(homog, LEAF_HOMOGENEOUS, LEAF_SAMPLE)).astype(np.uint8)


def table_leaves(mins, maxs, vtab, vbase, rmax, log2, limit, flag, amax, hconst):
    i0 = mins[..., 0].astype(np.int64) - vbase
    i1 = maxs[..., 0].astype(np.int64) - vbase
    amax[...] = range_max(rmax, log2, i0, i1)
    flag[...] = leaf_flags(amax, limit, i0 == i1)
    hconst[...] = np.take(vtab.astype(np.float32), i0, axis=0)


def halve(a: np.ndarray, pad, op) -> np.ndarray:
    """One pyramid level up: the binary ``op`` (np.bitwise_and, np.minimum, np.maximum) over
    2x2x2 blocks, one axis at a time (outside the grid counts as ``pad``)."""
    pz, py, px = (-(-n // 2) * 2 for n in a.shape)
    r = np.full((pz, py, px), pad, dtype=a.dtype)
    r[: a.shape[0], : a.shape[1], : a.shape[2]] = a
    r = op(r[0::2], r[1::2])
    r = op(r[:, 0::2], r[:, 1::2])
    return op(r[:, :, 0::2], r[:, :, 1::2])


def leaf_levels(flag, dims, off, bits, count, node):
    """The counts per level are spread to the whole leaf grid, top down, one level at a time
    (``count`` holds the leaves' counts only)."""
    levels = [((flag == LEAF_EMPTY) | ((flag == LEAF_SAMPLE) << 1) | ((flag == LEAF_HOMOGENEOUS) << 2)).astype(np.uint8)]
    for _ in range(1, len(dims)):
        levels.append(halve(levels[-1], 7, np.bitwise_and))
    bits[...] = np.concatenate([b.ravel() for b in levels])
    acc = np.zeros((1, 1, 1), np.int32)
    for b in reversed(levels):
        for axis, n in enumerate(b.shape):
            acc = np.take(acc, np.arange(n) >> 1, axis=axis)
        b32 = b.astype(np.int32)
        acc = acc + ((b32 & 1) | ((b32 & 2) << 7) | ((b32 & 4) << 14))
    count[: flag.size] = acc.ravel()
    n_empty = acc & 0xFF
    n_run = ((acc >> 8) & 0xFF) + (acc >> 16)
    node[...] = np.where(n_empty > 0, -n_empty, np.maximum(n_run - 1, 0))


def flat_leaves(codes, bsize, code, out):
    nbz, nby, nbx = out.shape
    for bz, by, bx in np.ndindex(nbz, nby, nbx):
        out[bz, by, bx] = (codes[bz * bsize:(bz + 1) * bsize + 1, by * bsize:(by + 1) * bsize + 1,
                                 bx * bsize:(bx + 1) * bsize + 1] == code).all()


def shell(flag, out):
    busy = flag != LEAF_EMPTY
    inner = np.zeros_like(busy)
    inner[1:-1, 1:-1, 1:-1] = busy[1:-1, 1:-1, 1:-1]
    for axis in range(3):
        for step in (1, -1):
            inner[1:-1, 1:-1, 1:-1] &= np.roll(busy, step, axis=axis)[1:-1, 1:-1, 1:-1]
    idx = np.argwhere(busy & ~inner)[:, ::-1]
    out[: len(idx)] = idx
    return len(idx)
