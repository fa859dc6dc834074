"""Plain-numpy twin of :func:`renderer._kernels.raycast.warp_composite`.

Same signature and semantics, vectorised over one screen z-slice at a time and with no ray
clipping (every slice of the screen box is tested for ownership), so it also checks that
the kernel's clipping never drops an owned voxel.  Only ``counts[:, 0]`` (owned samples)
is filled; the kernel's visit and leap counts have no twin here.
"""

from __future__ import annotations

import numpy as np

from ..view import unpermute_table
from .shading_ref import lut_lookup, shade_factor
from .raycast import MODE_MINIP, MODE_MIP, MODE_OVER_POST, MODE_OVER_PRE, ZNONE
from .sampling_ref import corner_reader, sample_points


def warp_composite(data, data_off, table, o, o_s, inv_affine, virt_affine, lo, hi, margin, ns_z, filt, mode,
                   lut, lut_lo, lut_scale, vtab, vbase, grey, normals, gpack, gscale, stab, shading, light, ka, kd, ks, shininess, ert,
                   use_tree, leaf_shift, leaf_flag, hconst, pyr_off, pyr_dims, leaf_node, leaf_dist, leaf_box,
                   tile_shift, tile_lo, tile_hi, pyr_min, pyr_max, row0, col0, out, zfirst, counts,
                   clip_out=False, rowq=None):
    """``clip_out`` as in the kernel.  The octree and tile arguments, ``grey`` and ``rowq`` are accepted and ignored: this twin never skips and
    always blends every channel, so it is also the reference the accelerated kernel is held to.
    It renders the whole window in one call (``renderer.threads.run``), so it has no
    ``part, nparts``."""
    corner = corner_reader(data, mode, shading, vtab, vbase, normals, gpack, gscale, stab)
    rows, cols = out.shape[:2]
    sy, sx = np.mgrid[row0:row0 + rows, col0:col0 + cols]
    acc = np.zeros((rows, cols, 4))
    if mode == MODE_MIP:
        acc[..., 0] = -np.inf
    elif mode == MODE_MINIP:
        acc[..., 0] = np.inf
    zf = np.full((rows, cols), ZNONE, dtype=np.int64)
    done = np.zeros((rows, cols), dtype=bool)
    owned_per_row = np.zeros(rows, dtype=np.int64)
    for sz in range(int(ns_z)):
        s = np.stack([sx, sy, np.full_like(sx, sz)], axis=-1).astype(np.float64)
        q = unpermute_table(table, o_s, o, s)
        own = ((q >= lo) & (q < hi)).all(-1)
        own &= ~done
        owned_per_row += own.sum(1)
        if not own.any():
            continue
        zf[own & (zf == ZNONE)] = sz
        # the kernel's evaluation order, so ties of zero-order hold (points exactly at k + 1/2)
        # round the same way: p = (A0 rx + A1 ry + (t - off)) + A2 rz, r = s - o_s
        so = s[own] - o_s
        p0 = inv_affine[:, 0] * so[:, :1] + inv_affine[:, 1] * so[:, 1:2] + (inv_affine[:, 3] - data_off)
        p = p0 + inv_affine[:, 2] * so[:, 2:3]
        v = sample_points(data, p, filt, corner)
        a = acc[own]
        if mode == MODE_OVER_PRE:
            t = (1.0 - a[:, 3])[:, None]
            a += t * v[:, :4]
        elif mode == MODE_OVER_POST:
            rgba = lut_lookup(lut, lut_lo, lut_scale, v[:, 0])
            rgb = rgba[:, :3]
            if shading:
                f, spec = shade_factor(v[:, 1:4], light, ka, kd, ks, shininess)
                rgb = np.minimum(rgb * f[:, None] + spec[:, None], 1.0)
            t = (1.0 - a[:, 3]) * np.where(rgba[:, 3] > 0.0, rgba[:, 3], 0.0)
            a[:, :3] += t[:, None] * rgb
            a[:, 3] += t
        elif mode == MODE_MIP:
            a[:, 0] = np.maximum(a[:, 0], v[:, 0])
            a[:, 1] += 1.0
        elif mode == MODE_MINIP:
            a[:, 0] = np.minimum(a[:, 0], v[:, 0])
            a[:, 1] += 1.0
        else:
            a[:, 0] += v[:, 0]
            a[:, 1] += 1.0
        acc[own] = a
        if mode in (MODE_OVER_PRE, MODE_OVER_POST):
            done |= own & (acc[..., 3] >= ert)
    if clip_out and mode in (MODE_OVER_PRE, MODE_OVER_POST):
        acc = np.clip(acc, 0.0, 1.0)
    out[...] = acc
    zfirst[...] = zf
    counts[:, 0] += owned_per_row
