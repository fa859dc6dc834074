"""Numba kernel of the picture's quantisation: float RGBA render -> 8-bit channels.

One pass per pixel: clip to [0, 1], scale by 255 and round half to even, all in float32,
which is the arithmetic of the numpy expression in the twin
(:mod:`renderer._kernels.quantise_ref`); the tests hold the two equal bit for bit.  The
numpy expression makes three float temporaries of the picture's size before the cast, each
newly allocated and page-faulted per frame; the kernel writes the bytes directly.  A NaN
becomes 0 here (its cast is undefined in numpy).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import follow_sources


@njit(nogil=True, cache=True, _nrt=False, error_model="numpy")
def quantise(rgba, out):
    """``out[r, c, k] = rint(clip(rgba[r, c, k], 0, 1) * 255)`` for the first
    ``out.shape[2]`` channels.  ``rgba`` float32 [rows, cols, >= k]; ``out`` uint8
    [rows, cols, k] (k = 3 for colour, 1 for grey)."""
    rows, cols, k = out.shape[0], out.shape[1], out.shape[2]
    one = np.float32(1.0)
    scale = np.float32(255.0)
    for r in range(rows):
        for c in range(cols):
            for ch in range(k):
                v = rgba[r, c, ch]
                if not v > 0:
                    v = np.float32(0.0)
                elif v > one:
                    v = one
                out[r, c, ch] = np.uint8(np.rint(v * scale))


follow_sources(quantise)
