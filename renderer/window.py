"""A volume of which this process holds only one box: a brick with its ghost layer.

:class:`WindowVolume` is a :class:`~renderer.volume.Volume` whose ``shape`` and ``stats``
are the whole volume's but whose voxels are only ``box`` = (start, stop), x y z data index,
half-open.  ``prepare`` / ``render_part`` index ``volume.data`` with global data indices;
the window translates them and refuses (ValueError naming both boxes) any read outside
the box, so a brick rendered from a window either reads exactly what the whole volume
would have given it or fails loudly - it never renders from missing voxels.

Why: on a cluster each worker keeps only its bricks (server/distributed.py), and the
per-brick caches (classification, normals, octree) live in the window's ``cache`` exactly
as they would in a whole Volume's.

:func:`resident_box` is the box a brick must hold so that every view at sampling >=
``min_sampling`` can render it (the ghost grows with ``1 / sampling``).
"""

from __future__ import annotations

import numpy as np

from .view import PERM_MARGIN, make_geometry, View
from .volume import LRU, Volume


class _Window:
    """``a`` [z, y, x] placed at data index ``start`` (x y z) inside a volume of ``shape_zyx``;
    indexed like the whole volume's array by three slices (global indices)."""

    def __init__(self, a: np.ndarray, start, shape_zyx):
        self.a = a
        self.start = tuple(int(v) for v in start)
        self.stop = tuple(s + n for s, n in zip(self.start, a.shape[::-1]))
        self.shape = tuple(int(n) for n in shape_zyx)
        self.dtype = a.dtype
        self.ndim = 3
        self.nbytes = a.nbytes

    def __getitem__(self, key):
        if not (isinstance(key, tuple) and len(key) == 3 and all(isinstance(k, slice) for k in key)):
            raise TypeError(f"a brick window is indexed by three slices (z, y, x), got {key!r}")
        local = []
        for k, s0, s1, n in zip(key, self.start[::-1], self.stop[::-1], self.shape):
            a, b, step = k.indices(n)
            if step != 1:
                raise TypeError("a brick window is read by contiguous slices")
            if a < s0 or b > s1:
                raise ValueError(f"read of data box {_box(key, self.shape)} outside this brick's window "
                                 f"{self.start}..{self.stop} (x y z): the brick needs a wider ghost layer")
            local.append(slice(a - s0, b - s0))
        return self.a[tuple(local)]


def _box(key, shape):
    idx = [k.indices(n)[:2] for k, n in zip(key, shape)][::-1]
    return tuple(i[0] for i in idx), tuple(i[1] for i in idx)


class WindowVolume(Volume):
    """The whole volume's shape, spacing and statistics over one box of its voxels.

    ``data`` [nz', ny', nx'] are the voxels of ``start`` .. ``start + data.shape[::-1]``
    (x y z); ``shape_zyx`` and ``stats`` (vmin, vmax, percentiles of the *whole* volume:
    transfer-function presets and lookup tables depend on them) come from the caller."""

    def __init__(self, data: np.ndarray, start, shape_zyx, stats: dict, spacing=(1.0, 1.0, 1.0), name: str = "volume",
                 modality: str = "unknown"):
        if not isinstance(data, np.ndarray) or data.ndim != 3:
            raise ValueError("a window's data must be a 3-D numpy array")
        self.data = _Window(data, start, shape_zyx)  # type: ignore[assignment]
        self.spacing, self.name, self.modality = tuple(spacing), name, modality
        self.cache = LRU()
        self._stats = dict(stats)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.data.shape  # type: ignore[return-value]

    @property
    def held_bytes(self) -> int:
        """Voxel bytes this window holds (its box, not the volume)."""
        return self.data.nbytes


def resident_box(shape_zyx, spacing_zyx, lo, hi, sampling: float = 1.0, min_sampling: float = 1.0):
    """Data index box (start, stop), x y z, covering every read of virtual brick [lo, hi) -
    cut at ``sampling`` - for any view and any sampling >= ``min_sampling`` with the same
    brick grid.

    The virtual cuts at another sampling are these scaled (within one virtual voxel); the
    read region is the brick mapped to data indices, grown by the largest permutation
    margin (``PERM_MARGIN`` virtual voxels of the finest sampling), two voxels for
    trilinear reads and the gradient's ghost (renderer.bricks.data_region), plus one
    virtual voxel of rounding."""
    geom = make_geometry(shape_zyx, View(0.0, 0.0, 0.0), spacing_zyx, sampling)
    n = np.array(geom.data_shape_zyx[::-1])
    spx = np.array(geom.spacing_zyx[::-1], dtype=np.float64)
    cut = geom.h / spx  # data voxels per virtual voxel of this plan
    read = spx.min() / spx / float(min_sampling)  # ... at the coarsest virtual grid asked for
    c = (n - 1) / 2.0
    p_lo = (np.asarray(lo, float) - geom.cv) * cut + c
    p_hi = (np.asarray(hi, float) - 1 - geom.cv) * cut + c
    m = np.ceil(PERM_MARGIN * np.maximum(read, cut) + cut) + 3
    start = np.clip(np.floor(p_lo - m), 0, n).astype(int)
    stop = np.clip(np.ceil(p_hi + m) + 1, 0, n).astype(int)
    return tuple(int(v) for v in start), tuple(int(v) for v in stop)
