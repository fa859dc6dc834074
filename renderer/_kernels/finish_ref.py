"""Plain-numpy twin of :mod:`renderer._kernels.finish` (same signature and semantics)."""

from __future__ import annotations

import numpy as np


def grey(acc, average, vmin, span, img, row0, col0):
    a = acc.astype(np.float64)
    hit = a[..., 1] > 0
    val = a[..., 0] / np.where(hit, a[..., 1], 1.0) if average else a[..., 0]
    g = np.where(hit, np.clip((val - vmin) / span, 0.0, 1.0), 0.0)
    img[row0:row0 + acc.shape[0], col0:col0 + acc.shape[1]] = np.stack([g, g, g, hit.astype(np.float64)], axis=-1)
