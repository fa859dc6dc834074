"""Plain-numpy twins of :mod:`renderer._kernels.normals` (vectorised, same arithmetic)."""

from __future__ import annotations

import numpy as np

from ..gradient import gradient
from .normals import FLAT, PACK_EXP_SHIFT, PACK_EXPONENTS, PACK_FLAT, PACK_MANT, PACK_MASK, PACK_SHIFTS, Q

SLAB = 32  # z-slices of gradient held at once (bounds the float32 scratch)


def slab_gradients(data, sp_zyx, off_zyx, shape_zyx, operator):
    """(za, zb, g) per slab of at most ``SLAB`` slices of the box of ``shape_zyx`` voxels
    at ``off_zyx`` of ``data[z, y, x]``: g float32 [zb - za, ny, nx, 3] is the gradient
    there (``renderer.gradient``), equal to the whole volume's (each slab is computed with a
    one-voxel ghost where the data goes on)."""
    (oz, oy, ox), (nz, ny, nx) = off_zyx, shape_zyx
    dz, dy, dx = data.shape
    for za in range(0, nz, SLAB):
        zb = min(nz, za + SLAB)
        g0 = (max(0, oz + za - 1), max(0, oy - 1), max(0, ox - 1))
        g1 = (min(dz, oz + zb + 1), min(dy, oy + ny + 1), min(dx, ox + nx + 1))
        g = gradient(data[g0[0]:g1[0], g0[1]:g1[1], g0[2]:g1[2]], sp_zyx, operator)
        yield za, zb, g[oz + za - g0[0]:oz + zb - g0[0], oy - g0[1]:oy + ny - g0[1], ox - g0[2]:ox + nx - g0[2]]


def gradient_encode(data, sp_zyx, off_zyx, k0, out):
    """Twin of the kernel: ``renderer.gradient``'s central differences, slab by slab, then
    :func:`encode`."""
    for za, zb, g in slab_gradients(data, np.asarray(sp_zyx, np.float64), off_zyx, out.shape, "central"):
        encode(g, k0, out[za:zb])


def _sign(v):
    return np.where(v >= 0.0, 1.0, -1.0)


def encode(grad, k0, out):
    if out.dtype == np.uint32:
        return _encode_packed(grad, k0, out)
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


def _encode_packed(grad, k0, out):
    g = grad.astype(np.float64)
    flat = (g * g).sum(-1) < 1e-20
    top = k0 + PACK_EXPONENTS - 1
    m = np.abs(g).max(-1)
    k = np.clip(np.frexp(m)[1].astype(np.int64) - 8, k0, top)
    mant = np.rint(g * np.ldexp(1.0, -k)[..., None]).astype(np.int64)
    over = (np.abs(mant).max(-1) > PACK_MANT) & (k < top)
    k = np.where(over, k + 1, k)
    mant = np.clip(np.rint(g * np.ldexp(1.0, -k)[..., None]).astype(np.int64), -PACK_MANT, PACK_MANT)
    word = (k - k0) << PACK_EXP_SHIFT
    for c, sh in enumerate(PACK_SHIFTS):
        word = word | ((mant[..., c] + PACK_MANT) << sh)
    out[...] = np.where(flat | (mant == 0).all(-1), PACK_FLAT, word).astype(np.uint32)


def unpack(words, scales):
    """The gradients float64 [..., 3] of packed words (uint32 [...]); ``scales`` float64
    [32] the weight of a mantissa per exponent (``renderer.normals.Packed.scales``)."""
    w = np.asarray(words, dtype=np.int64)
    scale = np.asarray(scales, dtype=np.float64)[w >> PACK_EXP_SHIFT]
    return np.stack([(((w >> sh) & PACK_MASK) - PACK_MANT) * scale for sh in PACK_SHIFTS], axis=-1)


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
