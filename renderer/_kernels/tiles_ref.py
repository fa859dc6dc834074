"""Plain-numpy twins of :mod:`renderer._kernels.tiles`: ``frame`` with numpy's inverses
(equal to the kernel module's cofactors in plain Python to rounding), ``z_ranges`` with the same bounds in the same
order of operations, computed for all leaves at once; then each leaf's tiles are widened in
turn."""

from __future__ import annotations

import numpy as np

from .tiles import SLACK


def frame(inv_affine, virt_affine, o_s, data_off, lo, hi, margin):
    a = inv_affine[:, :3]
    t = inv_affine[:, 3] - np.asarray(data_off, dtype=np.float64)
    ainv = np.linalg.inv(a)
    fwd = np.concatenate([ainv, (o_s - ainv @ t)[:, None]], axis=1)
    qlo, qhi = np.asarray(lo, np.float64) - margin, np.asarray(hi, np.float64) - 1.0 + margin
    q = np.array([[x, y, z] for z in (qlo[2], qhi[2]) for y in (qlo[1], qhi[1]) for x in (qlo[0], qhi[0])])
    s = (q - virt_affine[:, 3]) @ np.linalg.inv(virt_affine[:, :3]).T
    p = (s - o_s) @ a.T + t
    span = max(1.0, np.abs(p).max() + 1.0)
    return fwd, p.min(axis=0) - 1e-9 * span, p.max(axis=0) + 1e-9 * span


def z_ranges(shell, nb, leaf_shift, fwd, pmin, pmax, row0, col0, tile_shift, tile_lo, tile_hi):
    b = float(1 << leaf_shift)
    idx = shell  # (bx, by, bz) per leaf
    if not len(idx):
        return
    lo = idx * b
    hi = (idx + 1) * b
    lo = np.where(idx == 0, np.minimum(lo, pmin), lo)
    hi = np.where(idx == nb - 1, np.maximum(hi, pmax), hi)
    c, e, a = 0.5 * (lo + hi), 0.5 * (hi - lo), np.abs(fwd[:, :3])
    centre = np.stack([fwd[i, 0] * c[:, 0] + fwd[i, 1] * c[:, 1] + fwd[i, 2] * c[:, 2] + fwd[i, 3]
                       for i in range(3)], 1)
    half = np.stack([a[i, 0] * e[:, 0] + a[i, 1] * e[:, 1] + a[i, 2] * e[:, 2] for i in range(3)], 1)
    interior = ((idx > 0) & (idx < nb - 1)).all(axis=1)
    half[interior] = 0.5 * b * (a[:, 0] + a[:, 1] + a[:, 2])
    nty, ntx = tile_lo.shape
    tx0 = np.maximum(0, (np.floor(centre[:, 0] - half[:, 0] - SLACK).astype(np.int64) - col0) >> tile_shift)
    tx1 = np.minimum(ntx - 1, (np.ceil(centre[:, 0] + half[:, 0] + SLACK).astype(np.int64) - col0) >> tile_shift)
    ty0 = np.maximum(0, (np.floor(centre[:, 1] - half[:, 1] - SLACK).astype(np.int64) - row0) >> tile_shift)
    ty1 = np.minimum(nty - 1, (np.ceil(centre[:, 1] + half[:, 1] + SLACK).astype(np.int64) - row0) >> tile_shift)
    zl = np.floor(centre[:, 2] - half[:, 2]).astype(np.int64) - 1
    zh = np.ceil(centre[:, 2] + half[:, 2]).astype(np.int64) + 1
    for k in np.flatnonzero((tx0 <= tx1) & (ty0 <= ty1)):
        win = np.s_[ty0[k]:ty1[k] + 1, tx0[k]:tx1[k] + 1]
        np.minimum(tile_lo[win], zl[k], out=tile_lo[win])
        np.maximum(tile_hi[win], zh[k], out=tile_hi[win])
