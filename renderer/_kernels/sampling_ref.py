"""Plain-numpy twin of :mod:`renderer._kernels.sampling` (vectorised over points)."""

from __future__ import annotations

import numpy as np

from .raycast import MODE_OVER_POST, MODE_OVER_PRE
from .normals_ref import unpack
from .sampling import FILTER_ZOH


def sample_points(data, p, filt, corner=None):
    """Clamp-to-edge zoh/trilinear of data[z, y, x, :] at data indices p [M, 3] (x, y, z).

    ``corner(iz, iy, ix)`` -> [M, C] replaces the voxel read (per-corner classification)."""
    shape = np.array(data.shape[2::-1])  # nx, ny, nz
    if corner is None:
        d = data.astype(np.float64)
        corner = lambda iz, iy, ix: d[iz, iy, ix]  # noqa: E731
    if filt == FILTER_ZOH:
        i = np.clip(np.floor(p + 0.5).astype(np.int64), 0, shape - 1)
        return corner(i[:, 2], i[:, 1], i[:, 0])
    x = np.clip(p, 0.0, shape - 1.0)
    i0 = np.floor(x).astype(np.int64)
    i1 = np.minimum(i0 + 1, shape - 1)
    f = x - i0
    out = 0.0
    for cz in (0, 1):
        wz = f[:, 2] if cz else 1.0 - f[:, 2]
        iz = i1[:, 2] if cz else i0[:, 2]
        for cy in (0, 1):
            wy = f[:, 1] if cy else 1.0 - f[:, 1]
            iy = i1[:, 1] if cy else i0[:, 1]
            for cx in (0, 1):
                wx = f[:, 0] if cx else 1.0 - f[:, 0]
                ix = i1[:, 0] if cx else i0[:, 0]
                out = out + (wx * wy * wz)[:, None] * corner(iz, iy, ix)
    return out


def shaded_rows(rgba, st):
    """Premultiplied rows ``rgba`` float64 [..., 4] shaded as the kernel shades a corner
    (``sampling._shaded_rgb``): channel ``min(c * f + a * s, a)`` for ``st`` = (f, s) float64
    [..., 2] of its normal code; alpha unchanged."""
    a = rgba[..., 3:4]
    return np.concatenate([np.minimum(rgba[..., :3] * st[..., :1] + a * st[..., 1:2], a), a], axis=-1)


def corner_reader(data, mode, shading, vtab, vbase, normals, gpack, gscale, stab):
    """The per-corner read of the kernel's table modes (see raycast.sample), or None."""
    if mode == MODE_OVER_PRE and data.shape[3] == 1:
        vt = vtab.astype(np.float64)

        def pre(iz, iy, ix):
            rgba = vt[data[iz, iy, ix, 0].astype(np.int64) - vbase]
            if shading:
                rgba = shaded_rows(rgba, stab.astype(np.float64)[normals[iz, iy, ix]])
            return rgba
        return pre
    if mode == MODE_OVER_POST and shading and gscale.shape[0] > 0:
        d = data.astype(np.float64)

        def post(iz, iy, ix):
            return np.concatenate([d[iz, iy, ix, :1], unpack(gpack[iz, iy, ix], gscale)], axis=-1)
        return post
    return None
