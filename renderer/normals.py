"""PPS step 3, quantised: per-voxel normal codes and a per-frame shading table, or packed
gradients.

VolPack's and VTK's trick (Lacroute's shading tables): the normal of every voxel is stored
once as a 16-bit code (``renderer._kernels.normals``: octahedral, 255 x 255 directions, about
0.5 degree apart), and each frame shades the 65,536 codes instead of the N^3 voxels, because
the headlight moves with the view but the normals do not.  The warp looks the factors up per
corner (pre-classification: each corner's colour is shaded, then interpolated, as the exact
path does).

Post-classification shades the interpolated gradient, so there each voxel keeps its gradient
packed in 4 bytes, a shared exponent and three 9-bit mantissas (``renderer._kernels.normals``),
interpolated as the exact path interpolates the float32 gradient.

``normals="exact"`` keeps the float32 gradient (12 bytes per voxel) and exact shading;
``"quantized"`` stores 2 bytes per voxel (pre-classification) or 4 (post).  Its bounds
against exact normals (a code within 0.96 degree of its normal; a packed gradient within
sqrt(3) / 255.5 of its length; a rendered RMS error below a tenth of the zoh-vs-trilinear
difference) are tests/renderer/test_normals.py's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ._kernels import normals as kern
from ._kernels import normals_ref, readonly
from . import threads

NORMALS = ("exact", "quantized")
CODES = kern.CODES


@dataclass(frozen=True)
class Quantised:
    """Direction codes uint16 [nz, ny, nx] of a data box (2 bytes per voxel)."""

    codes: np.ndarray
    flat = kern.FLAT  # the code of a vanishing gradient

    @property
    def nbytes(self) -> int:
        return self.codes.nbytes


@dataclass(frozen=True)
class Packed:
    """Packed gradients uint32 [nz, ny, nx] of a data box (4 bytes per voxel) and the
    volume's lowest exponent ``k0``."""

    codes: np.ndarray
    k0: int
    flat = kern.PACK_FLAT  # the word of a vanishing gradient

    @property
    def nbytes(self) -> int:
        return self.codes.nbytes

    def scales(self) -> np.ndarray:
        """float64 [32]: ``2**(k0 + e)``, the weight of a mantissa with exponent ``e``."""
        return np.ldexp(1.0, self.k0 + np.arange(kern.PACK_EXPONENTS))


def wrap(volume, codes: np.ndarray, packed: bool):
    """The Packed (uint32 words of ``volume``) or Quantised (uint16 codes) of an array that
    :func:`encode_region` made before (``renderer.pipeline`` keeps the array alone in shared
    memory; the exponent follows from the volume)."""
    return Packed(codes, k0_for(volume)) if packed else Quantised(codes)


def k0_for(volume) -> int:
    """The lowest exponent of the packed gradients: 24 octaves below the longest possible
    gradient (the value range over the smallest spacing, along every axis).  The longest
    then needs exponent 17 of 31; every gradient whose largest component is above 2**-17
    of that keeps 8 bits of it."""
    st = volume.stats
    span = max(st["vmax"] - st["vmin"], 1e-30)
    gmax = span * math.sqrt(sum(1.0 / s**2 for s in volume.spacing))
    return int(math.floor(math.log2(gmax))) - 24


@lru_cache(maxsize=1)
def direction_table() -> np.ndarray:
    """float64 [CODES, 3]: the gradient direction (-N) of each code; 0 for FLAT and unused."""
    out = np.zeros((CODES, 3), dtype=np.float64)
    out[: kern.Q * kern.Q] = -normals_ref.decode(np.arange(kern.Q * kern.Q))
    return out


def encode_region(volume, start, stop, operator: str, backend: str = "numba",
                  packed: bool = False) -> Quantised | Packed:
    """The direction codes (or with ``packed`` the packed gradients) of the data box
    [start, stop) (x, y, z) of ``volume``, equal to the whole volume's there.  Central
    differences of an in-memory volume are computed per voxel by the encoding kernel
    (``gradient_encode``); another operator, or a window of a volume on disk, goes slab
    by slab through renderer.gradient's float32 array (each slab with a one-voxel ghost).
    Both give the same words (tests/renderer/test_normals.py)."""
    (x0, y0, z0), (x1, y1, z1) = start, stop
    out = np.empty((z1 - z0, y1 - y0, x1 - x0), dtype=np.uint32 if packed else np.uint16)
    k0 = k0_for(volume)
    off = np.array([z0, y0, x0], dtype=np.int64)
    if operator == "central" and isinstance(volume.data, np.ndarray):
        # in one threaded pass, no float32 gradient array (a window of a volume on disk,
        # renderer.window, is read slab by slab instead)
        sp = np.asarray(volume.spacing, dtype=np.float32)
        threads.run(backend, kern.gradient_encode, normals_ref.gradient_encode,
                    (readonly(volume.data), sp, off, k0, out))
    else:
        for za, zb, g in normals_ref.slab_gradients(volume.data, volume.spacing, off, out.shape, operator):
            threads.run(backend, kern.encode, normals_ref.encode, (np.ascontiguousarray(g), k0, out[za:zb]))
    return wrap(volume, out, packed)


def shading_table(light, lighting, backend: str = "numba") -> np.ndarray:
    """float32 [CODES, 2]: (ka + kd |N.L|, ks |N.L|^shininess) per code for the headlight."""
    out = np.empty((CODES, 2), dtype=np.float32)
    (kern.shading_table if backend == "numba" else normals_ref.shading_table)(
        direction_table(), np.asarray(light, dtype=np.float64), lighting.ka, lighting.kd, lighting.ks,
        lighting.shininess, out)
    return out
