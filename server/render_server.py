"""The persistent render server (HPL-97-116 Fig. 17: the render server that forks workers).

Process structure::

    parent (this module; asyncio, no numba kernels ever run here)
      |- owns one shared-memory block per volume (server.shm), loaded once at start-up
      |  and at run time (server.ingest)
      |- listens on a Unix socket (default) and/or TCP loopback (server.protocol frames)
      |- bounded queue of waiting render requests (server.scheduler: admission, dispatch,
      |  bricks) and the quality=auto tables (server.calibrations)
      |- W forked workers (server.supervisor forks, reaps and replaces them; server.worker
      |  is their main loop), each on its own socketpair channel
      `- (multiprocessing's resource tracker: unlinks the shm blocks if the parent is killed)

This module starts and stops the pieces, answers each client connection (its requests one
at a time; the web tier keeps a few open) and reports STATUS.  Every piece gets the one :class:`server.config.Settings`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import os
import signal
import socket
import time

from renderer.pipeline import RenderParams  # noqa: F401  imported before forking: numba's modules are shared

from . import memstat
from .calibrations import Calibrations
from .config import Settings
from .ingest import Ingest
from .protocol import Address, ErrorCode, Message, MsgType, ProtocolError, error, read_message, write_message
from .scheduler import Request, Scheduler
from .shm import VolumeStore
from .supervisor import Supervisor

log = logging.getLogger("permweb.render_server")


class RenderServer:
    def __init__(self, settings: Settings):
        if settings.workers < 1:
            raise ValueError("workers must be >= 1")
        if not settings.socket and not settings.render_tcp:
            raise ValueError("the render server needs a Unix socket path or a TCP loopback address")
        self.settings = settings
        self.store = VolumeStore()
        self.cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        self.stats = collections.Counter()
        self.started = time.time()
        self._servers: list[asyncio.base_events.Server] = []
        self._tasks: set[asyncio.Task] = set()
        self._closing = False
        self._answering = 0  # replies being written (a stop lets them go out)
        self._stopped: asyncio.Event | None = None
        self.addresses: list[Address] = []
        self.calibrations = Calibrations(settings.calibration_frames, settings.calibration_angles)
        if settings.dask_scheduler:  # frames go to a Dask cluster; without the setting Dask is never imported
            from .dask_backend import DaskSupervisor

            self.supervisor = DaskSupervisor(settings, self.store, self.stats, self.cores, self._task)
        else:
            self.supervisor = Supervisor(settings, self.store, self.stats, self.cores, self._task)
        self.scheduler = Scheduler(settings, self.store, self.stats, self.supervisor, self.calibrations, self.cores)
        self.supervisor.scheduler = self.scheduler
        self.ingest = Ingest(settings, self.store, self.stats, self.supervisor, self.scheduler)

    @property
    def dask(self) -> bool:
        return bool(self.settings.dask_scheduler)

    def load_volumes(self) -> None:
        from .shm import reclaim_orphans

        gone = reclaim_orphans()
        if gone:
            log.warning("reclaimed %d shared-memory blocks of dead render servers: %s", len(gone), ", ".join(gone))
        self.ingest.load_volumes()

    # ---- start-up ---------------------------------------------------------------------

    async def start(self) -> None:
        self._stopped = asyncio.Event()
        if self.settings.socket:  # before any worker is forked: a second instance forks none
            _prepare_socket_path(self.settings.socket)
        if not self.store.volumes:
            self.load_volumes()
        await self.supervisor.start()
        if self.settings.socket:
            path = self.settings.socket
            srv = await asyncio.start_unix_server(self._client, path=path, limit=1 << 20)
            os.chmod(path, 0o660)
            self._servers.append(srv)
            self.addresses.append(Address(path=path))
        if self.settings.render_tcp:
            a = Address.parse("tcp:" + self.settings.render_tcp)
            # bound here rather than by host name: start_server would resolve the name in
            # an executor thread, and the parent forks workers, so it keeps no threads
            fam = socket.AF_INET6 if ":" in a.host else socket.AF_INET
            lsock = socket.socket(fam, socket.SOCK_STREAM)
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lsock.bind(("127.0.0.1" if a.host == "localhost" else a.host, a.port))
            lsock.listen(128)
            srv = await asyncio.start_server(self._client, sock=lsock, limit=1 << 20)
            port = lsock.getsockname()[1]
            self._servers.append(srv)
            self.addresses.append(Address(host=a.host, port=port))
        log.info("render server %d listening on %s; %d workers, queue %d", os.getpid(),
                 ", ".join(map(str, self.addresses)), self.settings.workers, self.settings.queue_length)

    def _task(self, coro) -> asyncio.Task:
        t = asyncio.ensure_future(coro)
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)
        return t

    # ---- clients ----------------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One client connection: its requests, answered one at a time, until the client
        closes it, breaks the protocol, or sends nothing for :data:`KEEPALIVE_S` (the web
        tier keeps its connections open for the next request: web/client.py)."""
        self.stats["connections"] += 1
        try:
            wait = FIRST_MESSAGE_S
            while True:
                try:
                    async with asyncio.timeout(wait):
                        m = await read_message(reader)
                except ProtocolError as e:
                    self.stats["protocol_errors"] += 1
                    await _send(writer, error(e.code, str(e)))
                    return
                except asyncio.TimeoutError:
                    return
                if m is None or not await self._answer(m, reader, writer):
                    return
                wait = KEEPALIVE_S
        except (ConnectionError, BrokenPipeError):
            pass
        finally:
            writer.close()

    async def _answer(self, m: Message, reader, writer) -> bool:
        """Answer one request; False when the connection is done with (its client went
        away from a pending render)."""
        if m.type == MsgType.RENDER:
            return await self._render(m, reader, writer)
        if m.type == MsgType.QUALITY:
            return await self._render(m, reader, writer, kind="quality")
        if m.type == MsgType.STATUS:
            await write_message(writer, MsgType.STATUS_REPLY, self.status(bool(m.header.get("memory"))))
        elif m.type == MsgType.VOLUMES:
            await write_message(writer, MsgType.VOLUMES_REPLY, {"volumes": self.store.describe()})
        elif m.type == MsgType.ADD_VOLUME:
            await _send(writer, await self.ingest.add_volume(m.header.get("name")))
        elif m.type == MsgType.DROP_VOLUME:
            await _send(writer, self.ingest.drop_volume(m.header.get("name")))
        else:
            await _send(writer, error(ErrorCode.PROTOCOL, f"unexpected {m.type.name}"))
        return True

    async def _render(self, m: Message, reader, writer, kind: str = "render") -> bool:
        """RENDER / QUALITY: admit, wait for the answer or the client's EOF, reply.  Any
        byte from the client while its request is pending counts as its going away (a
        connection carries one request at a time): False then, and the connection closes."""
        req = self.scheduler.admit(m.header, reader, kind)
        if not isinstance(req, Request):
            await _send(writer, req)
            return True
        watch = asyncio.ensure_future(reader.read(1))  # b"" = EOF: the client has gone away
        try:
            await asyncio.wait({req.future, watch}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            spoke = watch.done()
            if not spoke:
                watch.cancel()
        if not req.future.done():
            self.scheduler.withdraw(req)
            return False  # in flight: the worker finishes, the scheduler counts it as abandoned
        self._answering += 1
        try:
            await _send(writer, self.scheduler.reply(req))
        finally:
            self._answering -= 1
        if not spoke:  # the cancelled read must let go of the reader before the next request's
            with contextlib.suppress(asyncio.CancelledError):
                await watch
        return not spoke

    # ---- status -----------------------------------------------------------------------

    def status(self, memory: bool = False) -> dict:
        ws = sorted(self.supervisor.workers.values(), key=lambda w: w.wid)
        st = {
            "pid": os.getpid(),
            "protocol": 1,
            "uptime_s": round(time.time() - self.started, 1),
            "ready": self.supervisor.ready() if self.dask else sum(1 for w in ws if w.state in ("idle", "busy")),
            "configured_workers": self.settings.workers,
            "unspawned": self.supervisor.unspawned,
            "cores": self.cores,
            "split": self.settings.split,
            "workers": [w.info() for w in ws],
            "queue": {"waiting": len(self.scheduler.queue), "capacity": self.settings.queue_length},
            "avg_frame_ms": round(self.scheduler.avg_frame_s * 1e3, 1),
            "stats": dict(self.stats),
            "volumes": self.store.names(),
            "volume_bytes": self.store.nbytes,
            "calibrations": self.calibrations.status(),
            "addresses": [str(a) for a in self.addresses],
            "event_loop": type(asyncio.get_running_loop()).__module__.split(".")[0],  # uvloop | asyncio
        }
        if self.dask:
            st["dask"] = self.supervisor.status()
        if memory:
            pids = {"parent": os.getpid(), **{f"worker{w.wid}": w.pid for w in ws}}
            tracker = _resource_tracker_pid()
            if tracker:
                pids["resource_tracker"] = tracker
            st["memory"] = memstat.tree(pids)
        return st

    # ---- shutdown ---------------------------------------------------------------------

    def request_stop(self) -> None:
        if self._stopped is not None:
            self._stopped.set()

    async def serve_forever(self) -> None:
        self._stopped = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop)
        try:
            await self.start()
            await self._stopped.wait()
        finally:
            await self.stop()

    async def stop(self) -> None:
        if self._closing:
            return
        self._closing = self.ingest.closing = True
        log.info("render server shutting down")
        for srv in self._servers:
            srv.close()
        self.scheduler.close()
        await self._drain(SHUTDOWN_GRACE_S)
        await self.supervisor.stop()
        for t in list(self._tasks):
            t.cancel()
        for a in self.addresses:
            if a.is_unix:
                try:
                    os.unlink(a.path)
                except FileNotFoundError:
                    pass
        self.store.close()


    async def _drain(self, grace: float) -> None:
        """Let the frames being rendered finish and their answers go out (up to ``grace`` s)."""
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and (self.supervisor.busy() or self._answering):
            await asyncio.sleep(0.02)


#: Seconds a stopping render server lets the frames in flight finish (then the workers go).
SHUTDOWN_GRACE_S = 10.0
#: Seconds a new connection has to send its first request, and an open one its next
#: (longer than the web tier keeps an idle connection: web.client.IDLE_S).
FIRST_MESSAGE_S = 30.0
KEEPALIVE_S = 120.0


async def _send(writer: asyncio.StreamWriter, m: Message) -> None:
    await write_message(writer, m.type, m.header, m.payload)


def _resource_tracker_pid() -> int | None:
    try:
        from multiprocessing import resource_tracker

        return resource_tracker._resource_tracker._pid  # noqa: SLF001 - diagnostics only
    except Exception:  # noqa: BLE001
        return None


def _prepare_socket_path(path: str) -> None:
    """Create the socket's directory (0700) and remove a stale socket, but never steal a
    live one (another render server answering there is an error)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, mode=0o700, exist_ok=True)
    if os.path.exists(path):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.settimeout(1.0)
            s.connect(path)
        except OSError:
            os.unlink(path)  # stale: nobody listens
        else:
            raise RuntimeError(f"another render server is already listening on {path}")
        finally:
            s.close()


def run(settings: Settings, log_level: str = "INFO") -> int:
    """Load the volumes and serve until SIGTERM / SIGINT; 2 when start-up fails (a bad
    ``--volume``: readers.VolumeError names it)."""
    logging.basicConfig(level=log_level.upper(), format="%(asctime)s %(name)s[%(process)d] %(levelname)s %(message)s")
    srv = None
    try:
        srv = RenderServer(settings)
        srv.load_volumes()
    except (ValueError, KeyError, RuntimeError, OSError) as e:
        log.error("cannot start: %s", e)
        if srv is not None:
            srv.store.close()  # the volumes loaded before the bad one
        return 2
    try:
        settings.run_loop(srv.serve_forever())
    except RuntimeError as e:
        log.error("%s", e)
        srv.store.close()
        return 2
    return 0
