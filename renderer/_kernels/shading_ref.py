"""Plain-numpy twins of :mod:`renderer._kernels.shading` (vectorised, same semantics)."""

from __future__ import annotations

import numpy as np


def lut_lookup(lut, lut_lo, lut_scale, values):
    """Vectorised piecewise-linear table lookup -> float64 [..., 4] (r, g, b, a)."""
    k = lut.shape[0]
    t = (np.asarray(values, dtype=np.float64) - lut_lo) * lut_scale
    t = np.where(t > 0.0, t, 0.0)  # NaN -> 0 as in the kernel
    t = np.minimum(t, k - 1.0)
    i = np.minimum(t.astype(np.int64), max(k - 2, 0))
    f = (t - i)[..., None]
    j = np.minimum(i + 1, k - 1)
    lut64 = lut.astype(np.float64)
    return lut64[i] * (1.0 - f) + lut64[j] * f


def shade_factor(g, light, ka, kd, ks, shininess):
    """Vectorised headlight: g [..., 3] -> (ambient+diffuse factor, specular), each [...]."""
    g = np.asarray(g, dtype=np.float64)
    g2 = (g * g).sum(-1)
    flat = g2 < 1e-20
    inv = 1.0 / np.sqrt(np.where(flat, 1.0, g2))
    ndl = np.abs(-(g @ np.asarray(light, dtype=np.float64)) * inv)
    spec = ks * ndl**shininess if ks > 0 else np.zeros_like(ndl)
    f = np.where(flat, ka + kd, ka + kd * ndl)
    return f, np.where(flat, 0.0, spec)


def value_table(lut, lut_lo, lut_scale, vbase, out):
    rgba = lut_lookup(lut, lut_lo, lut_scale, vbase + np.arange(out.shape[0], dtype=np.float64))
    a = rgba[:, 3:4]
    out[...] = np.concatenate([rgba[:, :3] * a, a], axis=-1)
