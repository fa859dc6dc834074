"""Numba kernels of the preprocessing stage: classification and (pre-classified) shading."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from . import follow_sources
from .shading import lut_lookup, shade_factor


@njit(parallel=True, cache=True)
def classify(volume, lut, lut_lo, lut_scale, out):
    """out[z, y, x] = premultiplied (a r, a g, a b, a) of the table lookup of volume[z, y, x]."""
    nz, ny, nx = volume.shape
    for z in prange(nz):
        rgba = np.zeros(4, dtype=np.float64)
        for y in range(ny):
            for x in range(nx):
                lut_lookup(lut, lut_lo, lut_scale, volume[z, y, x], rgba)
                a = rgba[3]
                out[z, y, x, 0] = a * rgba[0]
                out[z, y, x, 1] = a * rgba[1]
                out[z, y, x, 2] = a * rgba[2]
                out[z, y, x, 3] = a


@njit(parallel=True, cache=True)
def shade(classified, grad, light, ka, kd, ks, shininess, out):
    """Blinn-Phong headlight on premultiplied colours; specular is white, colours clip at a."""
    nz, ny, nx = classified.shape[0], classified.shape[1], classified.shape[2]
    for z in prange(nz):
        for y in range(ny):
            for x in range(nx):
                a = classified[z, y, x, 3]
                out[z, y, x, 3] = a
                if a <= 0.0:
                    out[z, y, x, 0] = 0.0
                    out[z, y, x, 1] = 0.0
                    out[z, y, x, 2] = 0.0
                    continue
                f, spec = shade_factor(grad[z, y, x, 0], grad[z, y, x, 1], grad[z, y, x, 2],
                                       light[0], light[1], light[2], ka, kd, ks, shininess)
                for c in range(3):
                    v = classified[z, y, x, c] * f + a * spec
                    out[z, y, x, c] = v if v < a else a


follow_sources(classify, shade)
