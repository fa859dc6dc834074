"""Volumes in and out of the render server: start-up loading, uploads, deletion.

Start-up: every configured volume (built-in name, file or DICOM folder) is loaded once into
a shared-memory block, then the uploads stored in the data root (a broken one is logged and
skipped).

Uploads.  The web tier stores an upload in the data root (server/storage.py) and sends
ADD_VOLUME {name}.  The parent resolves the name through ``Storage.source`` (strictly
inside the data root, no symbolic links) and forks a short-lived *reader helper* that runs
``readers.read_volume`` (a big DICOM series takes seconds; the event loop goes on serving
meanwhile), computes the value statistics, and streams header + voxels back over a
socketpair; the parent copies them into a new shared-memory block (its own, like the
start-up volumes), registers the name, and sends each live worker ADD_VOLUME {descriptor}
on its channel (the worker maps the block by name, read-only, without the resource
tracker).  A worker forked later inherits the block like any other.  A worker is not given
a job while such a message is unanswered.

DROP_VOLUME {name} removes the name (new requests: unknown volume), fails its queued
requests (``volume_deleted``), tells the workers to unmap it and unlinks the block; frames
being rendered from it finish (their pages stay until unmapped).  Only uploads can be
dropped: built-ins and ``--volume`` files are refused (``forbidden``).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import socket
import time

from .protocol import ErrorCode, Message, MsgType, ProtocolError, error, error_header, read_message, send_message
from .scheduler import unknown_volume
from .supervisor import after_fork, kill, reap

log = logging.getLogger("permweb.render_server")


class Ingest:
    def __init__(self, settings, store, stats: collections.Counter, supervisor, scheduler):
        self.settings, self.store, self.stats = settings, store, stats
        self.supervisor, self.scheduler = supervisor, scheduler
        self.adding: set[str] = set()
        self.closing = False
        self.storage = None
        if settings.data_root:
            from .storage import Storage

            self.storage = Storage(settings.data_root)

    def load_volumes(self) -> None:
        """Load every configured volume once and place it in shared memory, then the
        uploads stored in the data root (one that does not read is logged and skipped)."""
        from .volumes import builtin_names, load_volume

        for spec in self.settings.volumes:
            t0 = time.perf_counter()
            vol = load_volume(spec, max_voxels=self.settings.max_voxels)
            sv = self.store.add(vol, origin="builtin" if spec in builtin_names() else "file")
            del vol
            _log_volume(sv, t0)
        if self.storage is None:
            return
        from . import readers
        from .storage import StorageError

        for name in self.storage.names():
            t0 = time.perf_counter()
            if name in self.store or name in builtin_names():
                log.warning("stored volume %s not loaded: the name is taken by a built-in or --volume", name)
                continue
            try:
                path, kw = self.storage.source(name)
                vol = readers.read_volume(path, max_voxels=self.settings.max_voxels, **kw)
            except (StorageError, ValueError, OSError) as e:
                log.warning("stored volume %s not loaded: %s", name, e)
                continue
            sv = self.store.add(vol, name, origin="upload")
            del vol
            _log_volume(sv, t0)

    async def add_volume(self, name) -> Message:
        """ADD_VOLUME: read stored upload ``name`` (in a forked helper) into shared memory."""
        from .storage import NotFound, StorageError, validate_name
        from .volumes import builtin_names

        try:
            validate_name(name)
        except StorageError as e:
            return error(ErrorCode.BAD_NAME, str(e), field="name")
        if self.storage is None:
            return error(ErrorCode.NO_DATA_ROOT, "this render server has no data root; uploads are off")
        if name in self.store or name in self.adding or name in builtin_names():
            return error(ErrorCode.ALREADY_EXISTS, f"volume {name!r} is already loaded", field="name")
        if self.closing:
            return _shutting_down()
        self.adding.add(name)
        try:
            try:
                path, kw = self.storage.source(name)
            except NotFound as e:
                return error(ErrorCode.NOT_FOUND, str(e), field="name")
            except StorageError as e:
                return error(ErrorCode.BAD_VOLUME, str(e))
            t0 = time.perf_counter()
            res = await self._read_in_helper(name, path, kw)
            if isinstance(res, Message):
                self.stats["uploads_rejected"] += 1
                return self._without_paths(res, name)
            if self.closing:
                res.close()
                return _shutting_down()
            self.store.register(res)
            self.supervisor.add_volume(res.descriptor())
            self.stats["uploads_added"] += 1
            _log_volume(res, t0)
            return Message(MsgType.VOLUME_ADDED, {"volume": res.describe(), "read_ms": round((time.perf_counter() - t0) * 1e3, 1)})
        finally:
            self.adding.discard(name)

    def _without_paths(self, m: Message, name: str) -> Message:
        """A reader's message names the client's file, never where the data root is."""
        msg = m.header.get("message")
        if isinstance(msg, str):
            root = str(self.storage.root)
            msg = msg.replace(f"{root}/{name}/", "").replace(f"{root}/", "").replace(root, "<data root>")
            m = Message(m.type, {**m.header, "message": msg}, m.payload)
        return m

    async def _read_in_helper(self, name: str, path, kw: dict):
        """Fork a helper that reads ``path`` and streams it back; the filled (unregistered)
        SharedVolume, or an ERROR Message naming the problem."""
        parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        pid = os.fork()
        if pid == 0:  # the helper: never returns
            parent_sock.close()
            after_fork({child_sock.fileno()})
            code = 0
            try:
                _reader_helper(child_sock, path, self.settings.max_voxels, kw)
            except BaseException:  # noqa: BLE001
                code = 1
            finally:
                os._exit(code)
        child_sock.close()
        self.stats["reader_helpers"] += 1
        reader, writer = await asyncio.open_unix_connection(sock=parent_sock, limit=1 << 20)
        sv = None
        loop = asyncio.get_running_loop()
        timeout = self.settings.ingest_timeout
        deadline = loop.time() + timeout
        try:
            m = await asyncio.wait_for(read_message(reader), timeout)
            if m is None:
                return error(ErrorCode.READ_ERROR, f"the reader of {name!r} died")
            if m.type == MsgType.ERROR:
                return Message(MsgType.ERROR, m.header)
            h = m.header
            sv = self.store.allocate(name, h["shape"], h["dtype"], h["spacing"], h["modality"], h["stats"])
            n = sv.nbytes
            if n != h["nbytes"]:
                raise ProtocolError(f"reader announced {h['nbytes']} bytes for {n}")
            view = sv.shm.buf
            got = 0
            while got < n:
                chunk = await asyncio.wait_for(reader.read(min(1 << 22, n - got)), max(0.01, deadline - loop.time()))
                if not chunk:
                    raise ProtocolError(f"the reader of {name!r} stopped after {got} of {n} bytes")
                view[got:got + len(chunk)] = chunk
                got += len(chunk)
            del view
            done, sv = sv, None
            return done
        except asyncio.TimeoutError:
            return error(ErrorCode.TIMEOUT, f"reading {name!r} took longer than {timeout:g} s")
        except (ProtocolError, KeyError, TypeError, ValueError, OSError) as e:
            return error(ErrorCode.READ_ERROR, f"reading {name!r} failed: {e}")
        finally:
            if sv is not None:
                sv.close()
            writer.close()
            kill(pid)  # it has said all it will; a helper still reading after a timeout goes too
            await reap(pid)

    def drop_volume(self, name) -> Message:
        """DROP_VOLUME: forget an uploaded volume everywhere and unlink its block."""
        sv = self.store.volumes.get(name) if isinstance(name, str) else None
        if sv is None:
            return unknown_volume(name, self.store.names())
        if sv.origin != "upload":
            what = "a built-in volume" if sv.origin == "builtin" else "loaded at start-up (--volume)"
            return error(ErrorCode.FORBIDDEN, f"volume {name!r} is {what}; only uploaded volumes can be deleted",
                         field="volume")
        self.store.remove(name)
        failed = self.scheduler.drop_volume(name)
        self.supervisor.broadcast(MsgType.DROP_VOLUME, {"name": name})
        sv.close()  # unlink: the name is gone; workers' mappings keep the pages until they unmap
        self.stats["uploads_dropped"] += 1
        log.info("volume %s dropped (%d queued requests failed)", name, failed)
        return Message(MsgType.VOLUME_DROPPED, {"name": name, "failed_queued": failed})


def _shutting_down() -> Message:
    return error(ErrorCode.SHUTTING_DOWN, "render server is shutting down")


def _log_volume(sv, t0: float) -> None:
    log.info("volume %s (%s): %s %s, %.1f MB in shm %s (%.0f ms)", sv.name, sv.origin, "x".join(map(str, sv.shape)),
             sv.dtype, sv.nbytes / 1e6, sv.shm.name, (time.perf_counter() - t0) * 1e3)


def _reader_helper(sock: socket.socket, path, max_voxels: int, kw: dict) -> None:
    """In the forked reader helper: read the volume, send its header, then its voxels."""
    import numpy as np

    from .readers import read_volume

    sock.setblocking(True)
    try:
        vol = read_volume(path, max_voxels=max_voxels, **kw)
        a = np.ascontiguousarray(vol.data)
        header = {"shape": list(a.shape), "dtype": a.dtype.str, "spacing": list(vol.spacing), "modality": vol.modality,
                  "stats": vol.stats, "nbytes": int(a.nbytes)}
    except ValueError as e:  # VolumeError and Volume's own checks (NaN voxels ...)
        send_message(sock, MsgType.ERROR, error_header(ErrorCode.BAD_VOLUME, str(e)))
        return
    except MemoryError:
        send_message(sock, MsgType.ERROR, error_header(ErrorCode.BAD_VOLUME, "the volume does not fit in memory"))
        return
    except Exception as e:  # noqa: BLE001 - a reader bug must still answer
        send_message(sock, MsgType.ERROR, error_header(ErrorCode.READ_ERROR, f"{type(e).__name__}: {e}"))
        return
    send_message(sock, MsgType.VOLUME_ADDED, header)
    sock.sendall(memoryview(a).cast("B"))
