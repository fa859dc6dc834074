"""PPS step 2: classification, transfer function -> opacity and associated colour.

``classify(volume, tf, step_ratio)`` returns the pre-classified volume: float32
``[nz, ny, nx, 4]`` = (a r, a g, a b, a), colours opacity-weighted (associated, C~ = aC),
cached per (volume, transfer function, step).  Post-classification needs only the table
(:func:`table`); its voxels are classified per sample after resampling.
"""

from __future__ import annotations

import numpy as np

from ._kernels import pps
from ._kernels import pps_ref
from .transfer import TransferFunction
from .volume import Volume


def table(volume: Volume, tf: TransferFunction, step_ratio: float = 1.0):
    st = volume.stats
    return tf.table(st["vmin"], st["vmax"], step_ratio)


def classify(volume: Volume, tf: TransferFunction, step_ratio: float = 1.0, backend: str = "numba", region=None):
    """Pre-classified volume, or of ``region`` = (start, stop) data index box (x, y, z),
    cached per (TF, step, region).  Returns (array, was_cached)."""
    key = ("classified", tf.key, float(step_ratio), region)
    hit = volume.cache.get(key)
    if hit is not None:
        return hit, True
    data = volume.data
    if region is not None:
        (x0, y0, z0), (x1, y1, z1) = region
        data = data[z0:z1, y0:y1, x0:x1]
    lut, lo, scale = table(volume, tf, step_ratio)
    out = np.empty(data.shape + (4,), dtype=np.float32)
    (pps if backend == "numba" else pps_ref).classify(data, lut, lo, scale, out)
    return volume.cache.put(key, out), False
