"""Plain-numpy twin of :mod:`renderer._kernels.quantise` (same signature and semantics)."""

from __future__ import annotations

import numpy as np


def quantise(rgba, out):
    k = out.shape[2]
    out[...] = np.rint(np.clip(rgba[..., :k], 0.0, 1.0) * 255.0).astype(np.uint8)
