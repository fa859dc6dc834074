"""Numba kernels of the preprocessing stage: classification and (pre-classified) shading."""

from __future__ import annotations

from numba import njit, prange

from . import follow_sources, span, threaded
from .shading import lut_rgba, shade_factor


@threaded
def classify(volume, lut, lut_lo, lut_scale, out, part=0, nparts=1):
    """out[z, y, x] = premultiplied (a r, a g, a b, a) of the table lookup of volume[z, y, x],
    for this part's share of the slices z (``span``)."""
    nz, ny, nx = volume.shape
    z0, z1 = span(nz, part, nparts)
    for z in range(z0, z1):
        for y in range(ny):
            for x in range(nx):
                r, g, b, a = lut_rgba(lut, lut_lo, lut_scale, volume[z, y, x])
                out[z, y, x, 0] = a * r
                out[z, y, x, 1] = a * g
                out[z, y, x, 2] = a * b
                out[z, y, x, 3] = a


# Per frame (float volumes): stays a parfor; as a ``threaded`` plain function it was slower
# (docs/performance.md, sixth round).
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
