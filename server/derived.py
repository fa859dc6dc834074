"""Derived arrays of a shared volume in shared memory, one copy for every worker.

A volume's gradients, quantised normals and packed gradients depend on its voxels alone, not
on the transfer function or the view (``renderer.volume.Volume.shared``).  Each worker used
to build and keep its own: on the 512 x 512 x 250 CT that is 125 MB of direction codes and
250 MB of packed gradients per worker, and a pass of about 1.4 s each.  Here the first worker
that needs one builds it and publishes it as a block next to the volume's
(``/dev/shm/<volume block>-d<hash of the cache key>``); every other worker maps that block
read-only.

Publishing is atomic: the block is written under a temporary name and hard-linked to its
final name, which fails if another worker got there first (then that one's block is used and
the temporary one dropped), so two workers never keep two copies.  A block that cannot be
written (``/dev/shm`` full) leaves the array private to its worker, as before.

The render server's parent owns the blocks as it owns the volume's:
:meth:`server.shm.SharedVolume.close` unlinks them with the volume, and
:func:`server.shm.reclaim_orphans` takes those of a server that was killed.
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os

import numpy as np

#: Bytes before the array in a block: a JSON header (dtype, shape, the key), padded.
HEADER = 256
SHM_DIR = "/dev/shm"
#: Hex digits of the key's hash in a block's name.
DIGEST = 16
#: What follows the volume block's name in its derived blocks' names (and their temporaries').
SUFFIX = rf"-d[0-9a-f]{{{DIGEST}}}(\.\d+\.tmp)?"


def block_prefix(volume_block: str) -> str:
    """The name every derived block of the volume block ``volume_block`` starts with."""
    return f"{volume_block.lstrip('/')}-d"


class DerivedBlocks:
    """``get(key)`` / ``put(key, array)`` over the derived blocks of one volume block (the
    ``renderer.volume.Volume.shared`` protocol)."""

    def __init__(self, volume_block: str, shm_dir: str = SHM_DIR):
        self.prefix = block_prefix(volume_block)
        self.shm_dir = shm_dir
        # which volume block a derived block was made from: a block left by an earlier
        # server whose pid this one reuses is not this volume's
        st = os.stat(os.path.join(shm_dir, volume_block.lstrip("/")))
        self.token = f"{st.st_ino}-{st.st_ctime_ns}"

    def path(self, key) -> str:
        digest = hashlib.sha1(repr(key).encode()).hexdigest()[:DIGEST]
        return os.path.join(self.shm_dir, self.prefix + digest)

    def get(self, key) -> np.ndarray | None:
        """The published array of ``key`` (read-only, over the shared pages), or None."""
        try:
            fd = os.open(self.path(key), os.O_RDONLY)
        except FileNotFoundError:
            return None
        try:
            mm = mmap.mmap(fd, os.fstat(fd).st_size, mmap.MAP_SHARED, mmap.PROT_READ)
        finally:
            os.close(fd)
        try:
            head = json.loads(bytes(mm[:HEADER]).rstrip(b"\0 "))
            if head.get("key") != repr(key) or head.get("volume") != self.token:
                raise ValueError("not this volume's block")  # a hash collision, or a dead server's
            a = np.ndarray(tuple(head["shape"]), dtype=np.dtype(head["dtype"]), buffer=mm, offset=HEADER)
        except (ValueError, TypeError, KeyError, AttributeError):
            mm.close()  # not a block of ours (or a truncated one): build it instead
            return None
        a.flags.writeable = False
        return a

    def put(self, key, array: np.ndarray) -> np.ndarray:
        """Publish ``array`` under ``key``; the shared copy (this one's or an earlier
        publisher's), or ``array`` itself where no block can be written."""
        a = np.ascontiguousarray(array)
        final = self.path(key)
        head = json.dumps({"dtype": a.dtype.str, "shape": list(a.shape), "key": repr(key),
                           "volume": self.token}).encode()
        if len(head) > HEADER:
            return array  # a key too long to record: keep it private
        tmp = f"{final}.{os.getpid()}.tmp"
        try:
            with open(tmp, "wb") as f:
                f.write(head.ljust(HEADER, b"\0"))
                f.write(memoryview(a.reshape(-1)).cast("B"))
            try:
                os.link(tmp, final)
            except FileExistsError:
                pass  # another worker published it first: use theirs
        except OSError:
            return array  # /dev/shm full or not writable: stay private
        finally:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
        shared = self.get(key)
        return array if shared is None else shared


def _unlink(path: str) -> bool:
    try:
        os.unlink(path)
        return True
    except FileNotFoundError:
        return False


def unlink_all(volume_block: str, shm_dir: str = SHM_DIR) -> list[str]:
    """Unlink every derived block (and stale temporary) of ``volume_block``; their names."""
    prefix = block_prefix(volume_block)
    return [f for f in sorted(os.listdir(shm_dir)) if f.startswith(prefix) and _unlink(os.path.join(shm_dir, f))]
