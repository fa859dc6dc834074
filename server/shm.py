"""Volumes in shared memory: each loaded volume is copied once into a POSIX shared-memory
block (``multiprocessing.shared_memory``, i.e. a file in /dev/shm) owned by the render
server's parent process; forked workers inherit the mapping (MAP_SHARED, so the pages are
the same physical pages, not copy-on-write copies) and wrap it in a read-only ndarray view
and a fresh :class:`renderer.volume.Volume` of their own (own derived-array cache).

The parent keeps no other copy: after the copy into the block, the loaded array is dropped.
The block names carry the server's pid (``permweb-<pid>-<i>``) so that leftovers are easy
to attribute; the parent unlinks them on shutdown, and the multiprocessing resource
tracker unlinks them if the parent is killed; if the tracker is killed too (SIGKILL to the
whole process group, an OOM kill), the next render server to start reclaims the blocks
whose owner pid is dead (:func:`reclaim_orphans`) and leaves a live instance's alone.

A process that did not inherit a block - a worker forked *before* the volume was added
(a volume uploaded at run time), or a spawned process - attaches by name:
``SharedVolume.attach(desc)`` maps /dev/shm/<name> read-only from the descriptor the parent
publishes (``descriptor()``).  It deliberately bypasses ``multiprocessing.shared_memory``
in the attaching process: on Python < 3.13 attaching registers the block with *that*
process's resource tracker (which would unlink it when the process exits), and forked
workers have closed the tracker pipe they inherited.
"""

from __future__ import annotations

import itertools
import os
import re
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

from renderer.transfer import PRESETS, preset, presets_for
from renderer.volume import Volume

from .derived import SUFFIX, DerivedBlocks, unlink_all


@dataclass
class SharedVolume:
    """One volume's block, its ndarray view and the metadata a worker needs."""

    name: str
    shm: shared_memory.SharedMemory
    shape: tuple[int, int, int]
    dtype: str
    spacing: tuple[float, float, float]
    modality: str
    stats: dict
    owner: bool = True
    origin: str = "builtin"  # builtin (by name) | file (a --volume path) | upload (the data root)

    @property
    def array(self) -> np.ndarray:
        a = np.ndarray(self.shape, dtype=np.dtype(self.dtype), buffer=self.shm.buf)
        a.flags.writeable = False  # workers share it: nobody writes a voxel after start-up
        return a

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape)) * np.dtype(self.dtype).itemsize

    def volume(self) -> Volume:
        """A Volume over the shared pages (no copy), with a private cache, for one process."""
        v = Volume(self.array, self.spacing, name=self.name, modality=self.modality)
        v._stats = dict(self.stats)  # computed once in the parent; Volume would recompute lazily
        try:
            v.shared = DerivedBlocks(self.shm.name)  # its gradients and normals: once for all workers
        except OSError:
            pass  # the block is not in /dev/shm (being dropped): this process keeps its own
        return v

    def describe(self) -> dict:
        """The public record: GET /api/v1/volumes is built from this."""
        st = self.stats
        recommended = presets_for(self.modality)
        presets = []
        for p in sorted(PRESETS, key=lambda n: (n not in recommended, recommended.index(n) if n in recommended else 0)):
            try:
                tf = preset(p, st["vmin"], st["vmax"], st)
            except (ValueError, KeyError):
                continue  # a preset that cannot be placed on this value range
            presets.append({"name": p, "recommended": p in recommended, "grey": tf.is_grey,
                            "points": [list(r) for r in tf.points]})
        return {
            "name": self.name,
            "shape": list(self.shape),
            "dtype": np.dtype(self.dtype).name,
            "spacing": list(self.spacing),
            "modality": self.modality,
            "value_range": [st["vmin"], st["vmax"]],
            "percentiles": {k: v for k, v in st.items() if k.startswith("p")},
            "nbytes": self.nbytes,
            "shm": self.shm.name,
            "origin": self.origin,
            "deletable": self.origin == "upload",
            "recommended_presets": list(recommended),
            "presets": presets,
        }

    def descriptor(self) -> dict:
        return {"name": self.name, "shm": self.shm.name, "shape": list(self.shape), "dtype": self.dtype,
                "spacing": list(self.spacing), "modality": self.modality, "stats": self.stats}

    @classmethod
    def attach(cls, desc: dict) -> "SharedVolume":
        return cls(desc["name"], _ReadOnlyBlock(desc["shm"]), tuple(desc["shape"]), desc["dtype"],
                   tuple(desc["spacing"]), desc["modality"], desc["stats"], owner=False)

    def close(self) -> None:
        try:
            self.shm.close()
        except BufferError:
            pass  # a view is still alive in this process; the mapping goes with the process
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass
            unlink_all(self.shm.name)


class _ReadOnlyBlock:
    """A read-only mapping of /dev/shm/<name> with the ``name`` / ``buf`` / ``close`` of
    SharedMemory, but no resource-tracker registration and no unlink."""

    def __init__(self, name: str):
        import mmap

        fd = os.open(os.path.join("/dev/shm", name.lstrip("/")), os.O_RDONLY)
        try:
            size = os.fstat(fd).st_size
            self._mmap = mmap.mmap(fd, size, mmap.MAP_SHARED, mmap.PROT_READ)
        finally:
            os.close(fd)
        self.name = name
        self.buf = memoryview(self._mmap)

    def close(self) -> None:
        self.buf.release()
        self._mmap.close()

    def unlink(self) -> None:  # pragma: no cover - the owner unlinks
        raise PermissionError("only the render server's parent unlinks a volume block")


def share(volume: Volume, index: int = 0) -> SharedVolume:
    """Copy a loaded volume into a new shared-memory block (the only copy that stays)."""
    a = np.ascontiguousarray(volume.data)
    stats = dict(volume.stats)
    shm = shared_memory.SharedMemory(name=f"permweb-{os.getpid()}-{index}", create=True, size=max(1, a.nbytes))
    dst = np.ndarray(a.shape, dtype=a.dtype, buffer=shm.buf)
    dst[...] = a
    del dst
    return SharedVolume(volume.name, shm, tuple(a.shape), a.dtype.str, tuple(volume.spacing), volume.modality, stats)


# a volume's block, and its derived blocks (server.derived) with their temporaries
_BLOCK_RE = re.compile(rf"^permweb-(\d+)-\d+({SUFFIX})?$")


def _unlink_blocks(select, shm_dir: str) -> list[str]:
    """Unlink the blocks in ``shm_dir`` whose name matches ``_BLOCK_RE`` and ``select(match)``;
    the names that were unlinked."""
    gone = []
    for f in sorted(os.listdir(shm_dir)):
        m = _BLOCK_RE.match(f)
        if not m or not select(m):
            continue
        try:
            os.unlink(os.path.join(shm_dir, f))
            gone.append(f)
        except (FileNotFoundError, PermissionError):
            pass  # unlinked by someone else meanwhile, or another user's
    return gone


def reclaim_orphans(shm_dir: str = "/dev/shm") -> list[str]:
    """Unlink the volume blocks (and their derived blocks) of render servers that are gone
    (killed with SIGKILL, and their resource tracker with them); the blocks of a live
    process are never touched.
    The owner is the pid in the block's name; the names that were unlinked."""
    return _unlink_blocks(lambda m: int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))), shm_dir)


def unlink_derived(owner_pid: int, shm_dir: str = "/dev/shm") -> list[str]:
    """Unlink every derived block of ``owner_pid``'s volume blocks (the render server's
    parent, at its end: also those a worker published while their volume was being dropped)."""
    return _unlink_blocks(lambda m: int(m.group(1)) == owner_pid and m.group(2) is not None, shm_dir)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


class VolumeStore:
    """The render server's volumes by name, each in shared memory once.

    Volumes are added at start-up (:meth:`add`) and, for uploads, at run time: the block is
    :meth:`allocate`-d empty, filled, then :meth:`register`-ed (only then is the name
    visible); :meth:`remove` takes a name out (the caller closes/unlinks the block)."""

    def __init__(self):
        self.volumes: dict[str, SharedVolume] = {}
        self._index = itertools.count()  # block names are never reused, even after a removal

    def add(self, volume: Volume, name: str | None = None, origin: str = "builtin") -> SharedVolume:
        name = name or volume.name
        if name in self.volumes:
            raise ValueError(f"volume {name!r} is loaded twice")
        volume.name = name
        sv = share(volume, next(self._index))
        sv.origin = origin
        self.volumes[name] = sv
        return sv

    def allocate(self, name: str, shape, dtype: str, spacing, modality: str, stats: dict, origin: str = "upload") -> SharedVolume:
        """A new zero-filled block for a volume of that shape and dtype, not yet registered."""
        dt = np.dtype(dtype)
        nbytes = int(np.prod(shape)) * dt.itemsize
        shm = shared_memory.SharedMemory(name=f"permweb-{os.getpid()}-{next(self._index)}", create=True, size=max(1, nbytes))
        return SharedVolume(name, shm, tuple(int(x) for x in shape), dt.str, tuple(float(x) for x in spacing), modality,
                            dict(stats), origin=origin)

    def register(self, sv: SharedVolume) -> None:
        if sv.name in self.volumes:
            raise ValueError(f"volume {sv.name!r} is loaded twice")
        self.volumes[sv.name] = sv

    def remove(self, name: str) -> SharedVolume:
        return self.volumes.pop(name)

    def __contains__(self, name: str) -> bool:
        return name in self.volumes

    def __getitem__(self, name: str) -> SharedVolume:
        return self.volumes[name]

    def names(self) -> list[str]:
        return list(self.volumes)

    def describe(self) -> list[dict]:
        return [v.describe() for v in self.volumes.values()]

    @property
    def nbytes(self) -> int:
        return sum(v.nbytes for v in self.volumes.values())

    def close(self) -> None:
        for v in self.volumes.values():
            v.close()
        self.volumes.clear()
        unlink_derived(os.getpid())  # derived blocks published while their volume was dropped
