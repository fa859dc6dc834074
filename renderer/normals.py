"""PPS step 3, quantised: per-voxel normal codes and a per-frame shading table.

VolPack's and VTK's trick (Lacroute's shading tables): the normal of every voxel is stored
once as a 16-bit code (``renderer._kernels.normals``: octahedral, 255 x 255 directions, about
0.5 degree apart), and each frame shades the 65,536 codes instead of the N^3 voxels, because
the headlight moves with the view but the normals do not.  The warp looks the factors up per
corner (pre-classification: each corner's colour is shaded, then interpolated, as the exact
path does) or interpolates them per sample (post-classification).

Post-classification shades the interpolated gradient, so there the corners' gradients are
rebuilt from the direction code and a log-scale length code (1 byte, 4.5 % steps) and
interpolated as the exact path interpolates the float32 gradient.

``normals="exact"`` keeps the float32 gradient (12 bytes per voxel) and exact shading;
``"quantized"`` stores 3 bytes per voxel.  Its bounds against exact normals (a code within
0.96 degree of its normal, a rebuilt length within 3.3 %, and a rendered RMS error below a
tenth of the zoh-vs-trilinear difference) are tests/renderer/test_normals.py's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ._kernels import normals as kern
from ._kernels import normals_ref
from . import threads
from .gradient import gradient

NORMALS = ("exact", "quantized")
CODES = kern.CODES
SLAB = 32  # z-slices of gradient held at once while encoding (bounds the float32 scratch)


@dataclass(frozen=True)
class Quantised:
    """Quantised gradients of a data box: direction codes uint16 [nz, ny, nx], length codes
    uint8 [nz, ny, nx] (3 bytes per voxel) and the log2 of the shortest length kept."""

    codes: np.ndarray
    mags: np.ndarray
    lg_min: float

    @property
    def nbytes(self) -> int:
        return self.codes.nbytes + self.mags.nbytes

    def length_table(self) -> np.ndarray:
        """float32 [256]: the gradient length of each length code (0 for code 0)."""
        m = np.arange(256, dtype=np.float64)
        t = np.exp2(self.lg_min + (m - 1.0) * kern.MAG_OCTAVES / kern.MAG_STEPS)
        t[0] = 0.0
        return t.astype(np.float32)


def lg_min_for(volume) -> float:
    """log2 of the shortest gradient length kept: 16 octaves below the longest possible
    (the value range over the smallest spacing, along every axis)."""
    st = volume.stats
    span = max(st["vmax"] - st["vmin"], 1e-30)
    gmax = span * math.sqrt(sum(1.0 / s**2 for s in volume.spacing))
    return math.log2(gmax) - kern.MAG_OCTAVES


@lru_cache(maxsize=1)
def direction_table() -> np.ndarray:
    """float64 [CODES, 3]: the gradient direction (-N) of each code; 0 for FLAT and unused."""
    out = np.zeros((CODES, 3), dtype=np.float64)
    out[: kern.Q * kern.Q] = -normals_ref.decode(np.arange(kern.Q * kern.Q))
    return out


def encode_region(volume, start, stop, operator: str, backend: str = "numba") -> Quantised:
    """The quantised gradients of the data box [start, stop) (x, y, z) of ``volume``, equal
    to the whole volume's there (each slab's float32 gradient has a one-voxel ghost)."""
    (x0, y0, z0), (x1, y1, z1) = start, stop
    n = volume.shape[::-1]
    out = np.empty((z1 - z0, y1 - y0, x1 - x0), dtype=np.uint16)
    mag = np.empty(out.shape, dtype=np.uint8)
    lg_min = lg_min_for(volume)
    for za in range(z0, z1, SLAB):
        zb = min(z1, za + SLAB)
        g0 = (max(0, x0 - 1), max(0, y0 - 1), max(0, za - 1))
        g1 = (min(n[0], x1 + 1), min(n[1], y1 + 1), min(n[2], zb + 1))
        g = gradient(volume.data[g0[2]:g1[2], g0[1]:g1[1], g0[0]:g1[0]], volume.spacing, operator)
        g = g[za - g0[2]:zb - g0[2], y0 - g0[1]:y1 - g0[1], x0 - g0[0]:x1 - g0[0]]
        threads.run(backend, kern.encode, normals_ref.encode,
                    (np.ascontiguousarray(g), lg_min, out[za - z0:zb - z0], mag[za - z0:zb - z0]))
    return Quantised(out, mag, lg_min)


def shading_table(light, lighting, backend: str = "numba") -> np.ndarray:
    """float32 [CODES, 2]: (ka + kd |N.L|, ks |N.L|^shininess) per code for the headlight."""
    out = np.empty((CODES, 2), dtype=np.float32)
    (kern.shading_table if backend == "numba" else normals_ref.shading_table)(
        direction_table(), np.asarray(light, dtype=np.float64), lighting.ka, lighting.kd, lighting.ks,
        lighting.shininess, out)
    return out
