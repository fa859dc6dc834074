"""The in-memory volume: data ``[z, y, x]``, spacing, value statistics and per-volume caches.

Accepted dtypes: any integer or floating dtype up to 64 bits (uint8, uint16, int16, float32,
float64 are the tested ones).  NaN or infinite voxels are **rejected** with a ValueError
naming how many there are: a renderer cannot guess what a missing measurement should look
like, and silently mapping NaN to a colour would show tissue that is not there.
"""

from __future__ import annotations

import mmap
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .view import check_shape, check_spacing

PERCENTILES = (50, 75, 90, 98, 99)


#: Derived data (gradients, classified regions, octrees) a Volume may keep, in bytes.
CACHE_BYTES = 1 << 30


def _heap_bytes(a: np.ndarray) -> int:
    """The bytes of ``a`` this process holds on its own: none for a view of a mapping (a
    block in shared memory that every process maps, see :attr:`Volume.shared`)."""
    base = a
    while isinstance(base, np.ndarray):
        base = base.base
    return 0 if isinstance(base, mmap.mmap) else a.nbytes


def _nbytes(value) -> int:
    if isinstance(value, np.ndarray):
        return _heap_bytes(value)
    arrays = [v for v in getattr(value, "__dict__", {}).values() if isinstance(v, np.ndarray)]
    return sum(_heap_bytes(a) for a in arrays) + 64


class LRU:
    """A thread-safe least-recently-used cache for derived volumes, bounded by bytes.

    Bounded by size rather than entry count: one frame split into P bricks keeps about two
    entries per brick (classified region, octree), and each is reused at every view.  An
    object kept under two keys (the pipeline's latest octree of a kind is also its
    "octree-last") counts once."""

    def __init__(self, maxbytes: int = CACHE_BYTES):
        self.maxbytes = maxbytes
        self._d: OrderedDict = OrderedDict()
        self._ids: dict = {}  # key -> id of its value
        self._refs: dict = {}  # id -> [bytes, keys holding it]; every value is alive here, so ids are unique
        self._bytes = 0  # bytes of the distinct objects held, kept as entries come and go
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            if key in self._d:
                self._d.move_to_end(key)
                return self._d[key]
        return None

    def put(self, key, value):
        with self._lock:
            if key in self._d:
                del self._d[key]
                self._drop(key)
            self._d[key] = value
            self._add(key, value)
            while len(self._d) > 1 and self._bytes > self.maxbytes:
                old, _ = self._d.popitem(last=False)
                self._drop(old)
        return value

    def _add(self, key, value) -> None:
        i, n = id(value), _nbytes(value)
        self._ids[key] = i
        ref = self._refs.get(i)
        if ref is None:
            self._refs[i] = [n, 1]
            self._bytes += n
        else:  # the same object under one more key: counted once, at its size now
            self._bytes += n - ref[0]
            ref[0] = n
            ref[1] += 1

    def _drop(self, key) -> None:
        i = self._ids.pop(key)
        ref = self._refs[i]
        ref[1] -= 1
        if ref[1] == 0:
            del self._refs[i]
            self._bytes -= ref[0]

    @property
    def nbytes(self) -> int:
        with self._lock:
            return self._bytes

    def __len__(self) -> int:
        return len(self._d)


@dataclass(eq=False)
class Volume:
    data: np.ndarray
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = "volume"
    modality: str = "unknown"
    cache: LRU = field(default_factory=LRU, repr=False)
    #: Where the derived arrays that depend on the voxels alone (gradients, quantised normals,
    #: packed gradients: not on the TF or the view) can be kept once for every process that
    #: renders this volume, or None (each process its own, in :attr:`cache`).  An object with
    #: ``get(key) -> ndarray | None`` and ``put(key, array) -> ndarray`` (the array itself,
    #: or a read-only view of the one shared copy); the render server's is
    #: ``server.derived.DerivedBlocks``.  Arrays over a shared mapping cost :attr:`cache`'s
    #: byte budget nothing.
    shared: object | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        a = self.data
        if not isinstance(a, np.ndarray):
            raise ValueError(f"volume data must be a numpy array, got {type(a).__name__}")
        check_shape(a.shape)
        if a.dtype.kind not in "uif" or a.dtype.itemsize > 8:
            raise ValueError(f"volume dtype must be an integer or float type, got {a.dtype}")
        if a.dtype.kind == "f":
            bad = int(np.count_nonzero(~np.isfinite(a)))
            if bad:
                raise ValueError(f"volume contains {bad} NaN or infinite voxels; replace them before rendering")
        if not a.flags.c_contiguous:
            self.data = np.ascontiguousarray(a)
        self.spacing = check_spacing(self.spacing)
        self._stats: dict | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.data.shape)  # type: ignore[return-value]

    @property
    def stats(self) -> dict:
        """vmin, vmax and percentiles p50..p99 of the voxel values (computed once)."""
        if self._stats is None:
            d = self.data
            sub = d if d.size <= 2_000_000 else d.reshape(-1)[:: d.size // 2_000_000 + 1]
            pct = np.percentile(sub, PERCENTILES)
            st = {"vmin": float(d.min()), "vmax": float(d.max())}
            st.update({f"p{p}": float(v) for p, v in zip(PERCENTILES, pct)})
            self._stats = st
        return self._stats
