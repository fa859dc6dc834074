"""Numba device functions shared by the PPS and warp kernels: table lookup and shading.

The plain-numpy twin is :mod:`renderer._kernels.shading_ref` (vectorised, same order of
operations).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import follow_sources


@njit(inline="always")
def lut_at(lut, lut_lo, lut_scale, v):
    """(i, j, g, f): value v lies between rows i and j of ``lut``, with weights g and f."""
    k = lut.shape[0]
    t = (v - lut_lo) * lut_scale
    if not (t > 0.0):  # also catches NaN
        t = 0.0
    if t > k - 1:
        t = k - 1.0
    i = int(t)
    if i >= k - 1:
        i = k - 2 if k > 1 else 0
    f = t - i
    j = i + 1 if k > 1 else 0
    return i, j, 1.0 - f, f


@njit(inline="always")
def lut_rgba(lut, lut_lo, lut_scale, v):
    """:func:`lut_lookup` returning the 4 float64 values (r, g, b, a) instead of filling an array."""
    i, j, g, f = lut_at(lut, lut_lo, lut_scale, v)
    return (lut[i, 0] * g + lut[j, 0] * f, lut[i, 1] * g + lut[j, 1] * f,
            lut[i, 2] * g + lut[j, 2] * f, lut[i, 3] * g + lut[j, 3] * f)


@njit(inline="always")
def lut_lookup(lut, lut_lo, lut_scale, v, rgba):
    """Piecewise-linear table lookup into ``rgba[4]``: ``lut`` float32 [K, 4] holds
    (r, g, b, a) at K equally spaced values, value v sits at index ``(v - lut_lo) * lut_scale``
    (clamped to the ends; NaN maps to the first node)."""
    rgba[0], rgba[1], rgba[2], rgba[3] = lut_rgba(lut, lut_lo, lut_scale, v)


@njit(inline="always")
def power(x, p):
    """x ** p; by squaring when p is a whole number (the usual shininess), else pow():
    a few multiplies instead of a pow() call per shaded sample."""
    n = int(p)
    if n != p or n > 1024:
        return x**p
    r = 1.0
    while n > 0:
        if n & 1:
            r *= x
        x *= x
        n >>= 1
    return r


@njit(inline="always")
def power_of_square(c2, c, p):
    """c ** p for c = sqrt(c2) >= 0, from c2: c2 ** (n // 2) by squaring (times c if n is odd)
    when p is a whole number n, else pow().  The highlight's chain then starts at c2, before
    the square root."""
    n = int(p)
    if n != p or n > 1024:
        return c**p
    r = power(c2, n >> 1)
    if n & 1:
        r *= c
    return r


@njit(inline="always")
def shade_factor(gx, gy, gz, lx, ly, lz, ka, kd, ks, shininess):
    """Blinn-Phong headlight, two-sided, for the gradient (gx, gy, gz) and the unit light
    (lx, ly, lz): returns (ambient + diffuse factor, specular term).  A vanishing gradient
    (|g|^2 < 1e-20) gets ka + kd and no highlight.  |N.L| is sqrt((g.L)^2 / |g|^2), and the
    highlight |N.L|^p is computed from its square (:func:`power_of_square`)."""
    g2 = gx * gx + gy * gy + gz * gz
    if g2 < 1e-20:
        return ka + kd, 0.0
    d = gx * lx + gy * ly + gz * lz
    c2 = (d * d) / g2
    ndl = math.sqrt(c2)
    spec = 0.0
    if ks > 0.0:
        spec = ks * power_of_square(c2, ndl, shininess)
    return ka + kd * ndl, spec


@njit(cache=True)
def value_table(lut, lut_lo, lut_scale, vbase, out):
    """Premultiplied classification of every integer value: ``out[i]`` float32 [V, 4] is
    (a r, a g, a b, a) of the table lookup of value ``vbase + i``, rounded to float32 exactly
    as :func:`renderer._kernels.pps.classify` stores a classified voxel."""
    rgba = np.zeros(4, dtype=np.float64)
    for i in range(out.shape[0]):
        lut_lookup(lut, lut_lo, lut_scale, float(vbase + i), rgba)
        a = rgba[3]
        out[i, 0] = a * rgba[0]
        out[i, 1] = a * rgba[1]
        out[i, 2] = a * rgba[2]
        out[i, 3] = a


follow_sources(value_table)
