"""PPS step 1: the gradient, in object space, in data units per millimetre.

Operators (registry ``GRADIENTS``):
  ``central``  (f[i+1] - f[i-1]) / 2 per axis, one-sided at the edges (clamp-to-edge).
  ``sobel``    3x3x3 Sobel: the central difference along the axis, smoothed by (1, 2, 1)/4
               along the other two (clamp-to-edge), i.e. scipy.ndimage.sobel / 32 with
               mode="nearest" (tests hold it to that).

Output: float32 array ``[nz, ny, nx, 3]`` holding (gx, gy, gz) = (df/dx, df/dy, df/dz)
divided by the spacing, so shading uses true directions on anisotropic volumes.
"""

from __future__ import annotations

import numpy as np

GRADIENTS = ("central", "sobel")


def _pad1(f: np.ndarray) -> np.ndarray:
    return np.pad(f, 1, mode="edge")


def _central(fp: np.ndarray, axis: int) -> np.ndarray:
    """Central difference along ``axis`` of an edge-padded array, cropped back."""
    sl_hi = [slice(1, -1)] * 3
    sl_lo = [slice(1, -1)] * 3
    sl_hi[axis] = slice(2, None)
    sl_lo[axis] = slice(None, -2)
    return (fp[tuple(sl_hi)] - fp[tuple(sl_lo)]) * 0.5


def _smooth121(f: np.ndarray, axis: int) -> np.ndarray:
    fp = np.pad(f, [(1, 1) if a == axis else (0, 0) for a in range(3)], mode="edge")
    n = f.shape[axis]
    take = lambda start: np.take(fp, np.arange(start, start + n), axis=axis)  # noqa: E731
    return (take(0) + 2.0 * take(1) + take(2)) * 0.25


def gradient(volume: np.ndarray, spacing_zyx=(1.0, 1.0, 1.0), operator: str = "central") -> np.ndarray:
    """Gradient of ``volume[z, y, x]``; returns float32 ``[nz, ny, nx, 3]`` as (gx, gy, gz)."""
    if operator not in GRADIENTS:
        raise ValueError(f"gradient must be one of {', '.join(GRADIENTS)}, got {operator!r}")
    f = np.asarray(volume, dtype=np.float32)
    fp = _pad1(f)
    out = np.empty(f.shape + (3,), dtype=np.float32)
    # axis of the array for x, y, z and the matching spacing
    for comp, (axis, sp) in enumerate(((2, spacing_zyx[2]), (1, spacing_zyx[1]), (0, spacing_zyx[0]))):
        d = _central(fp, axis)
        if operator == "sobel":
            for other in range(3):
                if other != axis:
                    d = _smooth121(d, other)
        out[..., comp] = d / np.float32(sp)
    return out
