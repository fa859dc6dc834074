"""Numba kernel of the finish stage for the projection modes: accumulators -> grey image.

A MIP / MinIP / average subframe holds per ray ``acc[r, c, 0]`` (the extreme, or the sum)
and ``acc[r, c, 1]`` (> 0 where the ray owns a voxel: the sample count).  One pass writes
the picture's four channels per pixel, reading both accumulators of a pixel before it
writes, so ``img`` may be ``acc`` itself (the frame's accumulators become its image, and no
array of the image's size is allocated and page-faulted per frame).  The arithmetic is in
float64 and rounded to float32 once, as the numpy twin :mod:`renderer._kernels.finish_ref`
does it; the tests hold the two equal bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import follow_sources


@njit(nogil=True, cache=True, _nrt=False, error_model="numpy")
def grey(acc, average, vmin, span, img, row0, col0):
    """Write the grey picture of projection accumulators ``acc`` float32 [rows, cols, 4] into
    ``img[row0 + r, col0 + c, :]`` float32 [H, W, 4]: (g, g, g, 1) with
    ``g = clip((v - vmin) / span, 0, 1)`` where ``acc[r, c, 1] > 0`` (``v`` the extreme, or
    with ``average`` the sum over the count), (0, 0, 0, 0) elsewhere."""
    rows, cols = acc.shape[0], acc.shape[1]
    for r in range(rows):
        for c in range(cols):
            n = acc[r, c, 1]
            v = np.float64(acc[r, c, 0])
            g = np.float32(0.0)
            a = np.float32(0.0)
            if n > 0:
                if average:
                    v = v / np.float64(n)
                x = (v - vmin) / span
                if x < 0.0:
                    x = 0.0
                elif x > 1.0:
                    x = 1.0
                g = np.float32(x)
                a = np.float32(1.0)
            img[row0 + r, col0 + c, 0] = g
            img[row0 + r, col0 + c, 1] = g
            img[row0 + r, col0 + c, 2] = g
            img[row0 + r, col0 + c, 3] = a


follow_sources(grey)
