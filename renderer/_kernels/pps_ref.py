"""Plain-numpy twins of :mod:`renderer._kernels.pps` (same signatures, same semantics)."""

from __future__ import annotations

import numpy as np

from .shading_ref import lut_lookup, shade_factor


def classify(volume, lut, lut_lo, lut_scale, out):
    rgba = lut_lookup(lut, lut_lo, lut_scale, volume)
    a = rgba[..., 3:4]
    out[...] = np.concatenate([rgba[..., :3] * a, a], axis=-1)


def shade(classified, grad, light, ka, kd, ks, shininess, out):
    c = classified.astype(np.float64)
    a = c[..., 3:4]
    f, spec = shade_factor(grad, light, ka, kd, ks, shininess)
    rgb = np.minimum(c[..., :3] * f[..., None] + a * spec[..., None], a)
    rgb = np.where(a > 0.0, rgb, 0.0)
    out[...] = np.concatenate([rgb, a], axis=-1)
