"""PPS step 2: classification, transfer function -> opacity and associated colour.

``classify(volume, tf, step_ratio)`` returns the pre-classified volume: float32
``[nz, ny, nx, 4]`` = (a r, a g, a b, a), colours opacity-weighted (associated, C~ = aC),
cached per (volume, transfer function, step).  Post-classification needs only the table
(:func:`table`); its voxels are classified per sample after resampling.
"""

from __future__ import annotations

import numpy as np

from ._kernels import pps
from ._kernels import pps_ref, readonly, shading, shading_ref
from . import threads
from .transfer import TransferFunction
from .volume import Volume


def table(volume: Volume, tf: TransferFunction, step_ratio: float = 1.0):
    """The TF's lookup table over the volume's value range (``TransferFunction.table``:
    lut float32 [K, 4], lo, scale), cached per (TF, step): every composite frame asks for
    it, and a TF change asked twice (the table itself and the per-value table)."""
    key = ("lut", tf.key, float(step_ratio))
    hit = volume.cache.get(key)
    if hit is not None:
        return hit
    st = volume.stats
    lut, lo, scale = tf.table(st["vmin"], st["vmax"], step_ratio)
    lut.flags.writeable = False  # shared by every frame of this TF
    return volume.cache.put(key, (lut, lo, scale))


def classify(volume: Volume, tf: TransferFunction, step_ratio: float = 1.0, backend: str = "numba", region=None):
    """Pre-classified volume, or of ``region`` = (start, stop) data index box (x, y, z),
    cached per (TF, step, region).  Returns (array, was_cached)."""
    key = ("classified", tf.key, float(step_ratio), region, backend)
    hit = volume.cache.get(key)
    if hit is not None:
        return hit, True
    data = volume.data
    if region is not None:
        (x0, y0, z0), (x1, y1, z1) = region
        data = data[z0:z1, y0:y1, x0:x1]
    lut, lo, scale = table(volume, tf, step_ratio)
    out = np.empty(data.shape + (4,), dtype=np.float32)
    threads.run(backend, pps.classify, pps_ref.classify, (readonly(data), lut, lo, scale, out))
    return volume.cache.put(key, out), False


#: Largest value range classified per value (a 65,536-row table is 1 MiB of float32 RGBA).
MAX_TABLE_VALUES = 1 << 16


def value_table(volume: Volume, tf: TransferFunction, step_ratio: float = 1.0, backend: str = "numba"):
    """(vtab float64 [V, 4], vbase) with vtab[i] the premultiplied classification of value
    ``vbase + i``, for integer volumes whose values span at most ``MAX_TABLE_VALUES``; None
    otherwise.  Each row is exactly the float32 that :func:`classify` stores for a voxel of
    that value, so classifying per corner in the warp gives the pre-classified image without
    the 16-byte-per-voxel classified volume.  Cached per (TF, step)."""
    if volume.data.dtype.kind not in "iub":
        return None
    st = volume.stats
    vbase, vtop = int(np.floor(st["vmin"])), int(np.ceil(st["vmax"]))
    if vtop - vbase + 1 > MAX_TABLE_VALUES:
        return None
    key = ("value_table", tf.key, float(step_ratio), vbase, vtop, backend)
    hit = volume.cache.get(key)
    if hit is not None:
        return hit
    lut, lo, scale = table(volume, tf, step_ratio)
    out = np.empty((vtop - vbase + 1, 4), dtype=np.float32)
    (shading if backend == "numba" else shading_ref).value_table(lut, lo, scale, vbase, out)
    # float64 rows holding the float32 values exactly: the warp reads them without converting
    return volume.cache.put(key, (out.astype(np.float64), vbase))
