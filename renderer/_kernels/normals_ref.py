"""Plain-numpy twins of :mod:`renderer._kernels.normals` (vectorised, same arithmetic)."""

from __future__ import annotations

import numpy as np

from .normals import FLAT, MAG_OCTAVES, MAG_STEPS, Q


def _sign(v):
    return np.where(v >= 0.0, 1.0, -1.0)


def encode(grad, lg_min, out, mag):
    g = grad.astype(np.float64)
    g2 = (g * g).sum(-1)
    n = -g
    s = np.abs(n).sum(-1)
    s = np.where(g2 < 1e-20, 1.0, s)
    u, v = n[..., 0] / s, n[..., 1] / s
    neg = n[..., 2] < 0.0
    u, v = np.where(neg, (1.0 - np.abs(v)) * _sign(u), u), np.where(neg, (1.0 - np.abs(u)) * _sign(v), v)
    iu = np.floor((u * 0.5 + 0.5) * (Q - 1) + 0.5).astype(np.int64)
    iv = np.floor((v * 0.5 + 0.5) * (Q - 1) + 0.5).astype(np.int64)
    out[...] = np.where(g2 < 1e-20, FLAT, iu * Q + iv).astype(np.uint16)
    with np.errstate(divide="ignore"):
        m = 1 + np.floor((0.5 * np.log2(np.where(g2 < 1e-20, 1.0, g2)) - lg_min) * (MAG_STEPS / MAG_OCTAVES) + 0.5)
    mag[...] = np.where(g2 < 1e-20, 0, np.clip(m, 1, 255)).astype(np.uint8)


def decode(codes):
    """Unit normals [..., 3] of codes below Q * Q."""
    codes = np.asarray(codes, dtype=np.int64)
    iu, iv = codes // Q, codes % Q
    u = iu / (Q - 1) * 2.0 - 1.0
    v = iv / (Q - 1) * 2.0 - 1.0
    z = 1.0 - np.abs(u) - np.abs(v)
    neg = z < 0.0
    u, v = np.where(neg, (1.0 - np.abs(v)) * _sign(u), u), np.where(neg, (1.0 - np.abs(u)) * _sign(v), v)
    n = np.stack([u, v, z], axis=-1)
    return n / np.sqrt((n * n).sum(-1, keepdims=True))


def shading_table(directions, light, ka, kd, ks, shininess, out):
    n = directions[: Q * Q]
    ndl = np.abs(n @ np.asarray(light, dtype=np.float64))
    out[: Q * Q, 0] = ka + kd * ndl
    out[: Q * Q, 1] = ks * ndl**shininess if ks > 0 else 0.0
    out[Q * Q:, 0] = ka + kd
    out[Q * Q:, 1] = 0.0
