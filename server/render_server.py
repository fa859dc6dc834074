"""The persistent render server (HPL-97-116 Fig. 17: the render server that forks workers).

Process structure::

    parent (this module; asyncio, no numba kernels ever run here)
      |- owns one shared-memory block per volume (server.shm), loaded once at start-up
      |- listens on a Unix socket (default) and/or TCP loopback (server.protocol frames)
      |- bounded queue of waiting render requests (admission control)
      |- W forked workers (server.worker), each on its own socketpair channel
      `- (multiprocessing's resource tracker: unlinks the shm blocks if the parent is killed)

Why fork, and why from the parent: the volumes are mapped MAP_SHARED before the fork, so
every worker sees the same physical pages (total = one copy of each volume + per-worker
derived arrays and frame buffers; see ``STATUS {memory: true}``); the parent runs no
numba kernel, so no numba thread pool exists at fork time (forking a process whose
thread pool is running is unsafe); the parent also starts no threads at all (child reaping
polls ``waitpid(WNOHANG)`` from the loop rather than using an executor thread).  After the
fork the child closes every inherited socket (see ``worker.after_fork``).

Scheduling - whole frames vs bricks.  A request is dispatched when a worker is idle.  With
``split="auto"`` the policy (:func:`split_count`) cuts a request into brick tasks across
all idle workers when no other request is waiting (renderer.bricks: each worker renders
one brick of the shared volume, the parent merges the subframes in a binary tree and
encodes); whenever requests are waiting, each worker renders one whole frame, which
maximises throughput (no merge, no per-brick ghost-region PPS, no subframe traffic) and
treats every request alike.  The default is ``split="frames"``: the lone request instead
gets all cores through its job's numba thread count (``threads = cores // busy workers``,
the same shared-memory parallelism inside one worker), which measured faster on the
2-core host (head, shaded, 256^2: lone request 48-52 ms as one frame with 2 numba threads,
56-57 ms as 2 bricks, 82 ms as one frame with 1 thread; same throughput under load).
Bricks pay off when one frame's work is large against the merge and per-brick overheads
(large volumes, many workers); ``PERMWEB_SPLIT=auto`` turns them on.

Admission control: at most ``queue_length`` requests wait (plus one in flight per
worker); a request beyond that gets BUSY at once with a Retry-After estimate from the
recent frame times.  A client that closes its connection while its request waits is
dropped from the queue (counted in ``stats.dropped``) and never rendered; if it goes
while its frame is being rendered the result is discarded (``stats.abandoned``).

Volumes at run time (uploads).  The web tier stores an upload in the data root
(server/storage.py) and sends ADD_VOLUME {name}.  The parent resolves the name through
``Storage.source`` (strictly inside the data root, no symbolic links) and forks a
short-lived *reader helper* that runs ``readers.read_volume`` (a big DICOM series takes
seconds; the event loop goes on serving meanwhile), computes the value statistics, and
streams header + voxels back over a socketpair; the parent copies them into a new
shared-memory block (its own, like the start-up volumes), registers the name, and sends
each live worker ADD_VOLUME {descriptor} on its channel (the worker maps the block by name,
read-only, without the resource tracker).  A worker forked later inherits the block like
any other.  A worker is not given a job while such a message is unanswered.  DROP_VOLUME
{name} removes the name (new requests: unknown volume), fails its queued requests
(``volume_deleted``), tells the workers to unmap it and unlinks the block; frames being
rendered from it finish (their pages stay until unmapped).  Only uploads can be dropped:
built-ins and ``--volume`` files are refused (``forbidden``).  Stored uploads are loaded
again at start-up (a broken one is logged and skipped).

quality=auto.  A RENDER may carry ``quality: {budget_ms}``: the render server picks, with
renderer.quality.choose, the most accurate calibrated setting predicted to fit the budget
and renders with it (overriding filter, classification, sampling, ert, octree_threshold).
Calibrations are cached *in the parent*, per (volume, scene) - the scene being every
parameter but the view and those knobs (server.scene.scene_key) - LRU, dropped with their
volume.  Why the parent: a per-worker cache would calibrate every scene once per worker
(W x 2 angles x 10 candidates x frames renders, seconds each time, and a worker forked later
would start over), and two workers' tables would differ by timing noise, so the same
request could get a different setting depending on the worker it lands on.  With the table
in the parent, the first auto request for a scene is sent to one worker as a frame job that
also calibrates (``calibrate`` in the job; the reply carries the table); requests for the
same scene that arrive meanwhile wait in the queue (others pass them), later ones are
chosen in the parent (microseconds) and dispatched as ordinary frames (or bricks).  The
table is timed on whatever worker ran it, with the numba threads the dispatch gave it;
frames later rendered with fewer threads (a loaded server) take longer than predicted,
which X-Render-Ms shows.  QUALITY {volume, params} returns (calibrating if needed) the
table.  Calibrating jobs run under ``calibration_timeout``, not ``render_timeout``.

Failures: a job that raises in a worker is answered with ERROR and the worker carries on;
a worker that dies (its channel reaches EOF) is reaped and replaced, and the request it
was rendering is retried once on another worker (then ERROR worker_crashed) - a second
crash on the same request suggests the request itself kills workers.  A job running past
``render_timeout`` gets its worker killed (and replaced) and an ERROR timeout reply.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import itertools
import logging
import math
import os
import signal
import socket
import threading
import time
from dataclasses import dataclass, field

from renderer.pipeline import RenderParams  # noqa: F401  imported before forking: numba's modules are shared

from . import memstat, worker
from .protocol import Address, Message, MsgType, ProtocolError, frames, read_message, send_message, write_message
from .readers import DEFAULT_MAX_VOXELS
from .scene import calibration_from_json, choice_json, override, params_from_json, scene_key
from .shm import VolumeStore

log = logging.getLogger("permweb.render_server")

#: Formats the render server produces (the web API offers png and gif).
SERVER_FORMATS = ("png", "gif", "npy")


@dataclass
class ServerConfig:
    volumes: list[str] = field(default_factory=lambda: ["mri_head"])
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    socket: str | None = None
    tcp: str | None = None  # "127.0.0.1:PORT"
    queue_length: int = 16
    render_timeout: float = 60.0
    max_size: int = 2048
    numba_threads: int = 0  # 0 = adaptive
    warmup: bool = True
    split: str = "frames"  # "frames": whole frames only; "auto": bricks for a lone request
    data_root: str | None = None  # stored uploads (None: no uploads)
    max_voxels: int = DEFAULT_MAX_VOXELS
    ingest_timeout: float = 300.0
    calibration_frames: int = 3
    calibration_angles: int = 2
    calibration_timeout: float = 900.0
    calibrations_kept: int = 64

    @classmethod
    def from_settings(cls, s) -> "ServerConfig":
        return cls(volumes=list(s.volumes), workers=s.workers, socket=s.socket, tcp=s.render_tcp,
                   queue_length=s.queue_length, render_timeout=s.render_timeout, max_size=s.max_size,
                   numba_threads=s.numba_threads, warmup=s.warmup, split=s.split, data_root=s.data_root,
                   max_voxels=s.max_voxels, ingest_timeout=s.ingest_timeout, calibration_frames=s.calibration_frames,
                   calibration_angles=s.calibration_angles, calibration_timeout=s.calibration_timeout)


def calibration_angles(n: int) -> list[list[float]]:
    """The first ``n`` of renderer.quality.calibrate's own view angles."""
    import inspect

    from renderer import quality

    angles = inspect.signature(quality.calibrate).parameters["angles"].default
    return [list(a) for a in angles[: max(1, n)]]


def split_count(idle: int, waiting: int, can_brick: bool) -> int:
    """How many tasks to cut the next request into: bricks across all idle workers when
    nobody else waits and the workers can render bricks; else one whole frame."""
    if not can_brick or waiting > 0 or idle < 2:
        return 1
    return idle


@dataclass(eq=False)
class Request:
    id: int
    header: dict  # validated: volume, params, format, size
    reader: asyncio.StreamReader | None
    future: asyncio.Future
    t_arrived: float = field(default_factory=time.perf_counter)
    t_dispatched: float | None = None
    attempts: int = 0
    gone: bool = False
    parts: int = 1
    results: list = field(default_factory=list)
    kind: str = "render"  # render | quality (the calibration table only)
    qkey: str | None = None  # quality=auto / QUALITY: the calibration's scene key
    budget_ms: float | None = None
    calibrating: bool = False  # this request's job calibrates qkey
    choice: dict | None = None  # the setting the parent chose from a cached table
    scene_params: dict | None = None  # the params as asked (before a chosen setting overrides the knobs)
    block: str | None = None  # the volume's shm block when its calibration was dispatched

    def client_gone(self) -> bool:
        return self.gone or (self.reader is not None and self.reader.at_eof())


@dataclass(eq=False)
class Worker:
    wid: int
    pid: int
    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    state: str = "starting"  # starting | idle | busy | dead
    request: Request | None = None
    attempt: int = 0  # the request's attempt this worker's job belongs to
    job_started: float = 0.0
    timer: asyncio.TimerHandle | None = None
    jobs: int = 0
    busy_s: float = 0.0
    spawned: float = field(default_factory=time.time)
    warmup_ms: float | None = None
    threads: int | None = None
    job_types: tuple[str, ...] = ("frame",)
    timed_out: bool = False
    control: int = 0  # ADD_VOLUME / DROP_VOLUME messages not yet answered (no job meanwhile)

    def info(self) -> dict:
        return {"id": self.wid, "pid": self.pid, "state": self.state, "jobs": self.jobs, "pending_control": self.control,
                "busy_s": round(self.busy_s, 3), "warmup_ms": self.warmup_ms, "threads": self.threads,
                "job_types": list(self.job_types), "age_s": round(time.time() - self.spawned, 1)}


class RenderServer:
    def __init__(self, cfg: ServerConfig):
        if cfg.workers < 1:
            raise ValueError("workers must be >= 1")
        if not cfg.socket and not cfg.tcp:
            raise ValueError("the render server needs a Unix socket path or a TCP loopback address")
        self.cfg = cfg
        self.store = VolumeStore()
        self.workers: dict[int, Worker] = {}
        self.queue: collections.deque[Request] = collections.deque()
        self.cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        self.stats = collections.Counter()
        self.started = time.time()
        self.avg_frame_s = 0.5
        self._wid = itertools.count(1)
        self._rid = itertools.count(1)
        self._servers: list[asyncio.base_events.Server] = []
        self._tasks: set[asyncio.Task] = set()
        self._crash_times: collections.deque[float] = collections.deque(maxlen=10)
        self._closing = False
        self._unspawned = 0
        self._volumes: dict = {}
        self._stopped: asyncio.Event | None = None
        self.addresses: list[Address] = []
        self._adding: set[str] = set()
        self._calibrations: collections.OrderedDict[str, dict] = collections.OrderedDict()
        self._calibrating: set[str] = set()
        self.storage = None
        if cfg.data_root:
            from .storage import Storage

            self.storage = Storage(cfg.data_root)

    # ---- start-up ---------------------------------------------------------------------

    def load_volumes(self) -> None:
        """Load every configured volume once and place it in shared memory, then the
        uploads stored in the data root (one that does not read is logged and skipped)."""
        from .volumes import builtin_names, load_volume

        for spec in self.cfg.volumes:
            t0 = time.perf_counter()
            vol = load_volume(spec, max_voxels=self.cfg.max_voxels)
            sv = self.store.add(vol, origin="builtin" if spec in builtin_names() else "file")
            del vol
            self._log_volume(sv, t0)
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
                vol = readers.read_volume(path, max_voxels=self.cfg.max_voxels, **kw)
            except (StorageError, ValueError, OSError) as e:
                log.warning("stored volume %s not loaded: %s", name, e)
                continue
            sv = self.store.add(vol, name, origin="upload")
            del vol
            self._log_volume(sv, t0)

    @staticmethod
    def _log_volume(sv, t0: float) -> None:
        log.info("volume %s (%s): %s %s, %.1f MB in shm %s (%.0f ms)", sv.name, sv.origin, "x".join(map(str, sv.shape)),
                 sv.dtype, sv.nbytes / 1e6, sv.shm.name, (time.perf_counter() - t0) * 1e3)

    async def start(self) -> None:
        self._stopped = asyncio.Event()
        if not self.store.volumes:
            self.load_volumes()
        # Staggered start: the first worker warms up alone (compiling any kernel whose
        # numba cache is stale and writing the cache); the others are forked when it is
        # ready and then load the kernels from the cache in well under a second, instead
        # of W processes compiling the same kernels at once on the same cores.
        self._unspawned = self.cfg.workers - 1
        await self._spawn()
        if self.cfg.socket:
            path = self.cfg.socket
            _prepare_socket_path(path)
            srv = await asyncio.start_unix_server(self._client, path=path, limit=1 << 20)
            os.chmod(path, 0o660)
            self._servers.append(srv)
            self.addresses.append(Address(path=path))
        if self.cfg.tcp:
            a = Address.parse("tcp:" + self.cfg.tcp)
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
        self._task(self._reaper())
        log.info("render server %d listening on %s; %d workers, queue %d", os.getpid(),
                 ", ".join(map(str, self.addresses)), self.cfg.workers, self.cfg.queue_length)

    def _task(self, coro) -> asyncio.Task:
        t = asyncio.ensure_future(coro)
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)
        return t

    async def _spawn(self) -> Worker:
        parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        wid = next(self._wid)
        threads = self.cfg.numba_threads or max(1, self.cores // self.cfg.workers)
        if threading.active_count() > 1:
            log.warning("forking with %d threads alive; locks they hold would stay locked in the worker",
                        threading.active_count())
        forked = {name: sv.shm.name for name, sv in self.store.volumes.items()}
        pid = os.fork()
        if pid == 0:  # the child: never returns
            parent_sock.close()
            worker.after_fork({child_sock.fileno()})
            worker.run(child_sock, self.store.volumes, threads, self.cfg.warmup, bricks=self.cfg.split != "frames")
        child_sock.close()
        reader, writer = await asyncio.open_unix_connection(sock=parent_sock, limit=1 << 20)
        w = Worker(wid, pid, reader, writer)
        self.workers[wid] = w
        self.stats["spawned"] += 1
        # volumes added or dropped between the fork and now never reached this worker
        for name, shm_name in forked.items():
            if self.store.volumes.get(name) is None or self.store[name].shm.name != shm_name:
                self._control(w, MsgType.DROP_VOLUME, {"name": name})
        for name, sv in self.store.volumes.items():
            if forked.get(name) != sv.shm.name:
                self._control(w, MsgType.ADD_VOLUME, sv.descriptor())
        self._task(self._worker_loop(w))
        log.info("worker %d forked: pid %d", wid, pid)
        return w

    # ---- workers ----------------------------------------------------------------------

    async def _worker_loop(self, w: Worker) -> None:
        try:
            while True:
                m = await read_message(w.reader)
                if m is None:
                    break
                if m.type == MsgType.READY:
                    w.state, w.warmup_ms, w.threads = "idle", m.header.get("warmup_ms"), m.header.get("threads")
                    w.job_types = tuple(m.header.get("job_types", ("frame",)))
                    log.info("worker %d (pid %d) ready after %.0f ms warm-up", w.wid, w.pid, w.warmup_ms or 0)
                    self._pump()
                    while self._unspawned > 0 and not self._closing:
                        self._unspawned -= 1
                        await self._spawn()
                elif m.type in (MsgType.DONE, MsgType.FAIL):
                    self._job_finished(w, m)
                elif m.type in (MsgType.VOLUME_ADDED, MsgType.VOLUME_DROPPED):
                    w.control = max(0, w.control - 1)
                    if m.header.get("error"):
                        log.error("worker %d could not map volume %s (%s): replacing it", w.wid, m.header.get("name"),
                                  m.header["error"])
                        _kill(w.pid)  # its replacement inherits the block at fork
                    self._pump()
                else:
                    log.warning("worker %d sent unexpected %s", w.wid, m.type.name)
        except (ProtocolError, ConnectionError, OSError) as e:
            log.warning("worker %d channel error: %s", w.wid, e)
        await self._worker_exited(w)

    def _job_finished(self, w: Worker, m: Message) -> None:
        if w.timer:
            w.timer.cancel()
            w.timer = None
        req, w.request = w.request, None
        dt = time.perf_counter() - w.job_started
        w.busy_s += dt
        w.jobs += 1
        w.state = "idle"
        if m.type == MsgType.DONE:
            self.avg_frame_s = 0.8 * self.avg_frame_s + 0.2 * dt
            w.threads = m.header.get("threads", w.threads)
        if req is not None and req.calibrating and w.attempt == req.attempts:
            self._calibration_done(req, m.header.get("calibration") if m.type == MsgType.DONE else None)
        if req is not None and not req.future.done() and w.attempt == req.attempts:
            req.results.append(m)  # (a brick of an earlier, crashed attempt is ignored)
            if len(req.results) == req.parts:
                self._complete(req)
        self._pump()

    def _complete(self, req: Request) -> None:
        """All tasks of a request are back: one frame, or bricks to merge."""
        if req.parts == 1:
            m = req.results[0]
        else:
            m = self._combine_bricks(req)
        if req.client_gone():
            self.stats["abandoned"] += 1
        elif m.type == MsgType.DONE:
            self.stats["rendered"] += 1
        else:
            self.stats["failed"] += 1
        req.future.set_result(m)

    def _combine_bricks(self, req: Request) -> Message:
        """The parallel product: merge the bricks' subframes (binary tree), finish, encode.

        Runs in the parent's event loop (numpy + Pillow, no numba): a few ms for a 256^2
        image, during which the loop does not accept; fine for the lone-request case the
        bricks are used for."""
        failed = next((m for m in req.results if m.type != MsgType.DONE), None)
        if failed is not None:
            return failed
        import numpy as np

        from renderer import bricks
        from renderer.image import encode
        from renderer.pipeline import Stage
        from renderer.warp import Subframe

        t0 = time.perf_counter()
        h0 = req.header
        sv = self.store.volumes.get(h0["volume"])
        params = params_from_json(h0["params"], sv.stats if sv else None)
        parts = []
        for m in req.results:
            h = m.header
            rows, cols, ch = h["acc_shape"]
            n_acc = rows * cols * ch * 4
            acc = np.frombuffer(m.payload, np.float32, rows * cols * ch).reshape(rows, cols, ch)
            zf = np.frombuffer(m.payload, np.int32, rows * cols, offset=n_acc).reshape(rows, cols)
            sub = Subframe(acc, zf, h["row0"], h["col0"], h["owned"], h["visited"])
            parts.append(bricks.Part(h["index"], sub, [Stage(**st) for st in h["stages"]], h["ms"], h["grey"]))
        try:
            vol = self._parent_volume(h0["volume"])
        except KeyError:
            return Message(MsgType.FAIL, {"code": "volume_deleted", "message": f"volume {h0['volume']!r} was deleted"})
        merged = bricks.merge(parts, params, tuple(req.results[0].header["grid"]))
        image = bricks.finish(vol, params, merged)
        t1 = time.perf_counter()
        grey = all(q.grey for q in parts)
        try:
            data = encode(image, h0["format"], h0.get("size"), grey=grey)
        except ValueError as e:
            return Message(MsgType.FAIL, {"code": "bad_params", "message": str(e)})
        t2 = time.perf_counter()
        stages = bricks.combine_stages(parts) + [Stage("merge", "ran", (t1 - t0) * 1e3, f"binary tree of {len(parts)} subframes")]
        header = {
            "job": "bricks", "pid": os.getpid(), "threads": max(r.header.get("threads", 1) for r in req.results),
            # critical path: the slowest brick, then merge + finish
            "render_ms": round(max(q.ms for q in parts) + (t1 - t0) * 1e3, 3),
            "frame_ms": round(max(q.ms for q in parts) + (t1 - t0) * 1e3, 3),
            "encode_ms": round((t2 - t1) * 1e3, 3),
            "stages": [dataclasses.asdict(st) for st in stages],
            "stages_header": ", ".join(f"{st.name}={st.status}" for st in stages),
            "native_shape": list(image.shape[:2]), "grey": grey, "format": h0["format"], "bytes": len(data),
            "bricks": len(parts), "bricks_ms": [q.ms for q in parts],
        }
        return Message(MsgType.DONE, header, data)

    def _parent_volume(self, name: str):
        """A Volume over the shared block for merge/finish in the parent (stats only)."""
        v = self._volumes.get(name)
        if v is None:
            v = self._volumes[name] = self.store[name].volume()
        return v

    async def _worker_exited(self, w: Worker) -> None:
        was_ready = w.state != "starting"
        w.state = "dead"
        self.workers.pop(w.wid, None)
        if w.timer:
            w.timer.cancel()
        w.writer.close()
        status = await self._reap(w.pid)
        req, w.request = w.request, None
        if req is not None and req.calibrating:
            self._calibration_done(req, None)  # a retry (or the next request of that scene) calibrates again
        if not self._closing:
            self.stats["crashed"] += 1
            self._crash_times.append(time.monotonic())
            log.warning("worker %d (pid %d) exited: %s%s", w.wid, w.pid, _describe_status(status),
                        "" if was_ready else " during warm-up")
        if req is not None and not req.future.done():
            if w.timed_out:
                pass  # already answered
            elif req.attempts < 2 and not req.client_gone() and not self._closing:
                self.stats["retried"] += 1
                req.results.clear()
                self.queue.appendleft(req)
            else:
                self.stats["failed"] += 1
                req.future.set_result(Message(MsgType.ERROR, {
                    "code": "worker_crashed",
                    "message": f"the render worker died while rendering this request ({_describe_status(status)}); "
                               "it has been replaced",
                }))
        if not self._closing:
            await self._respawn_delay()
            if not self._closing:
                await self._spawn()
        self._pump()

    async def _respawn_delay(self) -> None:
        now = time.monotonic()
        recent = sum(1 for t in self._crash_times if now - t < 10.0)
        if recent >= 3:  # crash loop: back off so a broken install does not spin the CPU
            await asyncio.sleep(min(5.0, 0.25 * 2 ** (recent - 3)))

    async def _reap(self, pid: int, timeout: float = 5.0) -> int | None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                done, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                return None
            if done:
                return status
            if time.monotonic() > deadline:
                _kill(pid)
                deadline = time.monotonic() + timeout
            await asyncio.sleep(0.01)

    async def _reaper(self) -> None:
        """Belt and braces: notice a worker that died without its channel reporting EOF."""
        while not self._closing:
            await asyncio.sleep(1.0)
            for w in list(self.workers.values()):
                try:
                    done, _ = os.waitpid(w.pid, os.WNOHANG)
                except ChildProcessError:
                    done = w.pid
                if done:
                    w.writer.close()  # the worker loop sees EOF and replaces it

    def _on_timeout(self, w: Worker) -> None:
        req = w.request
        w.timed_out = True
        self.stats["timeouts"] += 1
        if req is not None and not req.future.done():
            self.stats["failed"] += 1
            what, limit = ("calibrating", self.cfg.calibration_timeout) if req.calibrating else ("rendering", self.cfg.render_timeout)
            req.future.set_result(Message(MsgType.ERROR, {
                "code": "timeout", "message": f"{what} took longer than {limit:g} s; the worker was restarted"}))
        log.warning("worker %d (pid %d) exceeded %.1f s: killing it", w.wid, w.pid, self.cfg.render_timeout)
        _kill(w.pid)

    # ---- dispatch ---------------------------------------------------------------------

    def idle_workers(self) -> list[Worker]:
        # in worker-id order, so brick i tends to land on the same worker (its brick cache)
        return sorted((w for w in self.workers.values() if w.state == "idle" and not w.control), key=lambda w: w.wid)

    def _next_request(self) -> Request | None:
        """The first waiting request that can go now: one whose scene is being calibrated by
        another request waits for that table (the others pass it)."""
        for req in self.queue:
            if req.qkey is None or req.client_gone() or req.qkey in self._calibrations or req.qkey not in self._calibrating:
                return req
        return None

    def _pump(self) -> None:
        """Hand waiting requests to idle workers (called whenever either changes)."""
        while self.queue and not self._closing:
            idle = self.idle_workers()
            if not idle:
                return
            req = self._next_request()
            if req is None:
                return
            self.queue.remove(req)
            if req.client_gone():
                req.gone = True
                self.stats["dropped"] += 1
                if not req.future.done():
                    req.future.set_result(Message(MsgType.ERROR, {"code": "gone", "message": "client went away"}))
                continue
            sv = self.store.volumes.get(req.header.get("volume"))
            if sv is None:  # deleted after this request was retried (a crash): as if it had been queued
                if not req.future.done():
                    req.future.set_result(Message(MsgType.ERROR, {"code": "volume_deleted", "field": "volume",
                                                                  "message": f"volume {req.header.get('volume')!r} was deleted"}))
                continue
            if req.qkey is not None:
                table = self._calibrations.get(req.qkey)
                if table is not None:
                    self._calibrations.move_to_end(req.qkey)
                    if req.kind == "quality":
                        req.future.set_result(Message(MsgType.QUALITY_REPLY, {**table, "cached": True}))
                        continue
                    self._apply_choice(req, table)
                else:
                    req.calibrating, req.block = True, sv.shm.name
                    self._calibrating.add(req.qkey)
            can_brick = self.cfg.split == "auto" and all("brick" in w.job_types for w in idle) and not req.calibrating
            n = split_count(len(idle), len(self.queue), can_brick)
            req.parts, req.results = n, []
            req.attempts += 1
            req.t_dispatched = req.t_dispatched or time.perf_counter()
            busy = sum(1 for w in self.workers.values() if w.state == "busy") + n
            threads = self.cfg.numba_threads or max(1, self.cores // busy)
            jobs = self._jobs_for(req, n, threads)
            for w, job in zip(idle[:n], jobs):
                self._start(w, req, job)

    def _apply_choice(self, req: Request, table: dict) -> None:
        """quality=auto with a cached table: choose here and override the knobs."""
        from renderer.quality import choose

        choice = choose(calibration_from_json(table), req.budget_ms)
        req.choice = choice_json(choice, req.budget_ms)
        req.header = {**req.header, "params": override(req.scene_params, choice.setting)}

    def _calibration_done(self, req: Request, table: dict | None) -> None:
        self._calibrating.discard(req.qkey)
        req.calibrating = False
        sv = self.store.volumes.get(table["volume"]) if table else None
        if table and (sv is None or sv.shm.name != req.block):
            log.info("calibration of %s discarded: the volume was deleted meanwhile", table["volume"])
        elif table:
            self._calibrations[req.qkey] = table
            self._calibrations.move_to_end(req.qkey)
            while len(self._calibrations) > self.cfg.calibrations_kept:
                self._calibrations.popitem(last=False)
            self.stats["calibrations"] += 1
            log.info("calibrated %s for %s in %.0f ms (worker pid %s): frontier %s", table["volume"], req.qkey,
                     table.get("calibration_ms", 0), table.get("pid"), " < ".join(table["frontier"]))

    def _jobs_for(self, req: Request, n: int, threads: int) -> list[dict]:
        h = req.header
        if req.calibrating:
            spec = {"angles": calibration_angles(self.cfg.calibration_angles), "frames": self.cfg.calibration_frames}
            if req.kind == "quality":
                return [{"job": "calibrate", "id": req.id, "volume": h["volume"], "params": h["params"],
                         "calibrate": spec, "threads": threads}]
            return [{"job": "frame", "id": req.id, "volume": h["volume"], "params": h["params"], "format": h["format"],
                     "size": h.get("size"), "threads": threads, "calibrate": spec, "budget_ms": req.budget_ms}]
        if n == 1:
            return [{"job": "frame", "id": req.id, "volume": h["volume"], "params": h["params"],
                     "format": h["format"], "size": h.get("size"), "threads": threads}]
        # bricks: every worker plans the same decomposition and renders part i
        return [{"job": "brick", "id": req.id, "volume": h["volume"], "params": h["params"],
                 "parts": n, "part": i, "threads": threads} for i in range(n)]

    def _start(self, w: Worker, req: Request, job: dict) -> None:
        w.state, w.request, w.job_started, w.timed_out = "busy", req, time.perf_counter(), False
        w.attempt = req.attempts
        w.writer.writelines(frames(MsgType.JOB, job))
        limit = self.cfg.calibration_timeout if job.get("calibrate") else self.cfg.render_timeout
        w.timer = asyncio.get_running_loop().call_later(limit, self._on_timeout, w)

    # ---- clients ----------------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            try:
                m = await asyncio.wait_for(read_message(reader), 30.0)
            except ProtocolError as e:
                self.stats["protocol_errors"] += 1
                await write_message(writer, MsgType.ERROR, {"code": e.code, "message": str(e)})
                return
            except asyncio.TimeoutError:
                return
            if m is None:
                return
            if m.type == MsgType.RENDER:
                await self._render(m, reader, writer)
            elif m.type == MsgType.QUALITY:
                await self._render(m, reader, writer, kind="quality")
            elif m.type == MsgType.STATUS:
                await write_message(writer, MsgType.STATUS_REPLY, self.status(bool(m.header.get("memory"))))
            elif m.type == MsgType.VOLUMES:
                await write_message(writer, MsgType.VOLUMES_REPLY, {"volumes": self.store.describe()})
            elif m.type == MsgType.ADD_VOLUME:
                r = await self.add_volume(m.header.get("name"))
                await write_message(writer, r.type, r.header)
            elif m.type == MsgType.DROP_VOLUME:
                r = self.drop_volume(m.header.get("name"))
                await write_message(writer, r.type, r.header)
            else:
                await write_message(writer, MsgType.ERROR, {"code": "protocol", "message": f"unexpected {m.type.name}"})
        except (ConnectionError, BrokenPipeError):
            pass
        finally:
            writer.close()

    def validate(self, h: dict) -> dict | Message:
        """The RENDER header checked here, before it takes a queue slot (the web tier has
        validated it already; this guards other clients).  ERROR replies name the field."""
        name = h.get("volume")
        if name not in self.store:
            return Message(MsgType.ERROR, {"code": "unknown_volume", "field": "volume",
                                           "message": f"unknown volume {name!r}; loaded: {', '.join(self.store.names())}",
                                           "allowed": self.store.names()})
        fmt = h.get("format", "png")
        if fmt not in SERVER_FORMATS:
            return Message(MsgType.ERROR, {"code": "bad_params", "field": "format", "allowed": list(SERVER_FORMATS),
                                           "message": f"format must be one of {', '.join(SERVER_FORMATS)}, got {fmt!r}"})
        size = h.get("size")
        if size is not None and not (isinstance(size, int) and 16 <= size <= self.cfg.max_size):
            return Message(MsgType.ERROR, {"code": "bad_params", "field": "size",
                                           "message": f"size must be an integer in [16, {self.cfg.max_size}], got {size!r}"})
        params = h.get("params") or {}
        if not isinstance(params, dict):
            return Message(MsgType.ERROR, {"code": "bad_params", "field": "params", "message": "params must be an object"})
        try:
            params_from_json(params, self.store[name].stats)
        except (TypeError, ValueError) as e:
            msg = str(e)
            fld = next((k for k in params if msg.startswith(k) or f"'{k}'" in msg), None)
            return Message(MsgType.ERROR, {"code": "bad_params", "field": fld, "message": msg})
        out = {"volume": name, "params": params, "format": fmt, "size": size}
        q = h.get("quality")
        if q is not None:
            b = q.get("budget_ms") if isinstance(q, dict) else None
            if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0:
                return Message(MsgType.ERROR, {"code": "bad_params", "field": "budget_ms",
                                               "message": f"quality.budget_ms must be a number > 0 (milliseconds), got {b!r}"})
            out["quality"] = {"budget_ms": float(b)}
        return out

    def retry_after(self) -> int:
        waiting = len(self.queue) + sum(1 for w in self.workers.values() if w.state == "busy")
        return max(1, math.ceil(waiting * self.avg_frame_s / max(1, len(self.workers))))

    async def _render(self, m: Message, reader, writer, kind: str = "render") -> None:
        self.stats["requests" if kind == "render" else "quality_requests"] += 1
        v = self.validate(m.header if kind == "render" else {**m.header, "format": "png", "quality": None})
        if isinstance(v, Message):
            self.stats["invalid"] += 1
            await write_message(writer, v.type, v.header)
            return
        if self._closing:
            await write_message(writer, MsgType.BUSY, {"retry_after": 5, "message": "render server is shutting down"})
            return
        if len(self.queue) >= self.cfg.queue_length and not (self.idle_workers() and not self.queue):
            self.stats["busy"] += 1
            await write_message(writer, MsgType.BUSY, {
                "retry_after": self.retry_after(), "queued": len(self.queue), "capacity": self.cfg.queue_length,
                "message": f"render queue full ({len(self.queue)} waiting for {len(self.workers)} workers)"})
            return
        req = Request(next(self._rid), v, reader, asyncio.get_running_loop().create_future(), kind=kind)
        if kind == "quality" or "quality" in v:
            req.qkey, req.scene_params = scene_key(v["volume"], v["params"]), v["params"]
            req.budget_ms = v.get("quality", {}).get("budget_ms")
            table = self._calibrations.get(req.qkey)
            if kind == "quality" and table is not None:  # no queue slot needed
                self._calibrations.move_to_end(req.qkey)
                await write_message(writer, MsgType.QUALITY_REPLY, {**table, "cached": True})
                return
        self.queue.append(req)
        self._pump()
        watch = asyncio.ensure_future(reader.read(1))  # b"" = EOF: the client has gone away
        try:
            await asyncio.wait({req.future, watch}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            if not watch.done():
                watch.cancel()
        if not req.future.done():
            req.gone = True
            if req in self.queue:
                self.queue.remove(req)
                self.stats["dropped"] += 1
                log.info("request %d dropped: client went away while queued", req.id)
                req.future.set_result(Message(MsgType.ERROR, {"code": "gone", "message": "client went away"}))
            return  # in flight: the worker finishes, _complete counts it as abandoned
        res: Message = req.future.result()
        if res.type == MsgType.QUALITY_REPLY:  # a table that was cached by the time the request was dispatched
            await write_message(writer, res.type, res.header)
        elif res.type == MsgType.DONE and kind == "quality":
            await write_message(writer, MsgType.QUALITY_REPLY, {**res.header["calibration"], "cached": False})
        elif res.type == MsgType.DONE:
            now = time.perf_counter()
            h = dict(res.header)
            if h.pop("calibration", None) is not None:
                h["calibrated"] = True  # this request ran the calibration
            elif req.choice is not None:
                h["quality"], h["calibrated"] = req.choice, False
            h.update(queue_ms=round(((req.t_dispatched or now) - req.t_arrived) * 1e3, 3),
                     server_ms=round((now - req.t_arrived) * 1e3, 3), workers=req.parts,
                     worker_pids=[r.header.get("pid") for r in req.results], attempts=req.attempts,
                     workers_total=len(self.workers))
            await write_message(writer, MsgType.IMAGE, h, res.payload)
        else:
            await write_message(writer, MsgType.ERROR, res.header)

    # ---- volumes at run time -----------------------------------------------------------

    def _control(self, w: Worker, mtype: MsgType, header: dict) -> None:
        """An ADD_VOLUME / DROP_VOLUME on a worker's channel (ordered with its jobs)."""
        if w.state == "dead":
            return
        w.control += 1
        w.writer.writelines(frames(mtype, header))

    async def add_volume(self, name) -> Message:
        """ADD_VOLUME: read stored upload ``name`` (in a forked helper) into shared memory."""
        from .storage import NotFound, StorageError, validate_name
        from .volumes import builtin_names

        def err(code, message, **kw):
            return Message(MsgType.ERROR, {"code": code, "message": message, **kw})

        try:
            validate_name(name)
        except StorageError as e:
            return err("bad_name", str(e), field="name")
        if self.storage is None:
            return err("no_data_root", "this render server has no data root; uploads are off")
        if name in self.store or name in self._adding or name in builtin_names():
            return err("already_exists", f"volume {name!r} is already loaded", field="name")
        if self._closing:
            return err("shutting_down", "render server is shutting down")
        self._adding.add(name)
        try:
            try:
                path, kw = self.storage.source(name)
            except NotFound as e:
                return err("not_found", str(e), field="name")
            except StorageError as e:
                return err("bad_volume", str(e))
            t0 = time.perf_counter()
            res = await self._read_in_helper(name, path, kw)
            if isinstance(res, Message):
                self.stats["uploads_rejected"] += 1
                return res
            if self._closing:
                res.close()
                return err("shutting_down", "render server is shutting down")
            self.store.register(res)
            for w in list(self.workers.values()):
                self._control(w, MsgType.ADD_VOLUME, res.descriptor())
            self.stats["uploads_added"] += 1
            self._log_volume(res, t0)
            return Message(MsgType.VOLUME_ADDED, {"volume": res.describe(), "read_ms": round((time.perf_counter() - t0) * 1e3, 1)})
        finally:
            self._adding.discard(name)

    async def _read_in_helper(self, name: str, path, kw: dict):
        """Fork a helper that reads ``path`` and streams it back; the filled (unregistered)
        SharedVolume, or an ERROR Message naming the problem."""
        parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        pid = os.fork()
        if pid == 0:  # the helper: never returns
            parent_sock.close()
            worker.after_fork({child_sock.fileno()})
            code = 0
            try:
                _reader_helper(child_sock, path, self.cfg.max_voxels, kw)
            except BaseException:  # noqa: BLE001
                code = 1
            finally:
                os._exit(code)
        child_sock.close()
        self.stats["reader_helpers"] += 1
        reader, writer = await asyncio.open_unix_connection(sock=parent_sock, limit=1 << 20)
        sv = None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.cfg.ingest_timeout
        try:
            m = await asyncio.wait_for(read_message(reader), self.cfg.ingest_timeout)
            if m is None:
                return Message(MsgType.ERROR, {"code": "read_error", "message": f"the reader of {name!r} died"})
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
            return Message(MsgType.ERROR, {"code": "timeout", "message": f"reading {name!r} took longer than {self.cfg.ingest_timeout:g} s"})
        except (ProtocolError, KeyError, TypeError, ValueError, OSError) as e:
            return Message(MsgType.ERROR, {"code": "read_error", "message": f"reading {name!r} failed: {e}"})
        finally:
            if sv is not None:
                sv.close()
            writer.close()
            _kill(pid)  # it has said all it will; a helper still reading after a timeout goes too
            await self._reap(pid)

    def drop_volume(self, name) -> Message:
        """DROP_VOLUME: forget an uploaded volume everywhere and unlink its block."""
        sv = self.store.volumes.get(name) if isinstance(name, str) else None
        if sv is None:
            return Message(MsgType.ERROR, {"code": "unknown_volume", "field": "volume", "allowed": self.store.names(),
                                           "message": f"unknown volume {name!r}; loaded: {', '.join(self.store.names())}"})
        if sv.origin != "upload":
            what = "a built-in volume" if sv.origin == "builtin" else "loaded at start-up (--volume)"
            return Message(MsgType.ERROR, {"code": "forbidden", "field": "volume",
                                           "message": f"volume {name!r} is {what}; only uploaded volumes can be deleted"})
        self.store.remove(name)
        self._volumes.pop(name, None)
        for k in [k for k, t in self._calibrations.items() if t.get("volume") == name]:
            del self._calibrations[k]
        failed = 0
        for req in [r for r in self.queue if r.header.get("volume") == name]:
            self.queue.remove(req)
            failed += 1
            if not req.future.done():
                req.future.set_result(Message(MsgType.ERROR, {"code": "volume_deleted", "field": "volume",
                                                              "message": f"volume {name!r} was deleted"}))
        for w in list(self.workers.values()):
            self._control(w, MsgType.DROP_VOLUME, {"name": name})
        sv.close()  # unlink: the name is gone; workers' mappings keep the pages until they unmap
        self.stats["uploads_dropped"] += 1
        log.info("volume %s dropped (%d queued requests failed)", name, failed)
        return Message(MsgType.VOLUME_DROPPED, {"name": name, "failed_queued": failed})

    # ---- status -----------------------------------------------------------------------

    def status(self, memory: bool = False) -> dict:
        ws = sorted(self.workers.values(), key=lambda w: w.wid)
        st = {
            "pid": os.getpid(),
            "protocol": 1,
            "uptime_s": round(time.time() - self.started, 1),
            "ready": sum(1 for w in ws if w.state in ("idle", "busy")),
            "configured_workers": self.cfg.workers,
            "unspawned": self._unspawned,
            "cores": self.cores,
            "split": self.cfg.split,
            "workers": [w.info() for w in ws],
            "queue": {"waiting": len(self.queue), "capacity": self.cfg.queue_length},
            "avg_frame_ms": round(self.avg_frame_s * 1e3, 1),
            "stats": dict(self.stats),
            "volumes": self.store.names(),
            "volume_bytes": self.store.nbytes,
            "calibrations": {"cached": len(self._calibrations), "running": len(self._calibrating),
                             "frames": self.cfg.calibration_frames, "angles": self.cfg.calibration_angles},
            "addresses": [str(a) for a in self.addresses],
        }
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
        await self.start()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop)
        try:
            await self._stopped.wait()
        finally:
            await self.stop()

    async def stop(self) -> None:
        if self._closing:
            return
        self._closing = True
        log.info("render server shutting down")
        for srv in self._servers:
            srv.close()
        while self.queue:
            req = self.queue.popleft()
            if not req.future.done():
                req.future.set_result(Message(MsgType.ERROR, {"code": "shutting_down", "message": "render server is shutting down"}))
        for w in list(self.workers.values()):
            w.writer.close()  # EOF on its channel: the worker exits
        deadline = time.monotonic() + 3.0
        for w in list(self.workers.values()):
            while time.monotonic() < deadline:
                try:
                    done, _ = os.waitpid(w.pid, os.WNOHANG)
                except ChildProcessError:
                    break
                if done:
                    break
                await asyncio.sleep(0.02)
            else:
                _kill(w.pid)
        for t in list(self._tasks):
            t.cancel()
        for a in self.addresses:
            if a.is_unix:
                try:
                    os.unlink(a.path)
                except FileNotFoundError:
                    pass
        self.store.close()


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
        send_message(sock, MsgType.ERROR, {"code": "bad_volume", "message": str(e)})
        return
    except MemoryError:
        send_message(sock, MsgType.ERROR, {"code": "bad_volume", "message": "the volume does not fit in memory"})
        return
    except Exception as e:  # noqa: BLE001 - a reader bug must still answer
        send_message(sock, MsgType.ERROR, {"code": "read_error", "message": f"{type(e).__name__}: {e}"})
        return
    send_message(sock, MsgType.VOLUME_ADDED, header)
    sock.sendall(memoryview(a).cast("B"))


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _describe_status(status: int | None) -> str:
    if status is None:
        return "exit status unknown"
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = str(sig)
        return f"killed by {name}"
    return f"exit code {os.WEXITSTATUS(status)}"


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


def main(argv: list[str] | None = None) -> int:
    """``python -m server`` / ``permweb render-server``."""
    import argparse

    ap = argparse.ArgumentParser(prog="permweb render-server", description="Persistent render server (forks render workers)")
    add_server_options(ap)
    ns = ap.parse_args(argv)
    return run_from_args(ns)


def add_server_options(ap, web: bool = False) -> None:
    """Options shared by `permweb render-server` and `permweb serve` (defaults: PERMWEB_ settings)."""
    ap.add_argument("--volume", action="append", dest="volumes", metavar="NAME_OR_PATH",
                    help="volume to load (repeatable; default: PERMWEB_VOLUMES or mri_head)")
    ap.add_argument("--workers", type=int, default=None, help="render workers (default: CPU count)")
    ap.add_argument("--socket", default=None, help="Unix socket path of the render server")
    ap.add_argument("--render-tcp", default=None, metavar="127.0.0.1:PORT", help="also/instead listen on TCP loopback")
    ap.add_argument("--queue-length", type=int, default=None, help="requests that may wait before 'busy'")
    ap.add_argument("--numba-threads", type=int, default=None, help="numba threads per job (0 = adaptive)")
    ap.add_argument("--no-warmup", action="store_true", help="skip the per-worker JIT warm-up")
    ap.add_argument("--split", choices=("frames", "auto"), default=None,
                    help="frames: one whole frame per worker (default); auto: a lone request is cut into bricks across idle workers")
    ap.add_argument("--data-root", default=None,
                    help="where uploads are stored (default: PERMWEB_DATA_ROOT or ~/.cache/permweb/volumes)")
    ap.add_argument("--log-level", default="INFO")


def settings_from_args(ns):
    from .config import Settings

    keys = ("volumes", "workers", "socket", "render_tcp", "queue_length", "numba_threads", "host", "port", "split", "data_root")
    over = {k: getattr(ns, k) for k in keys if getattr(ns, k, None) is not None}
    if getattr(ns, "no_warmup", False):
        over["warmup"] = False
    return Settings(**over)


def run_from_args(ns) -> int:
    logging.basicConfig(level=ns.log_level.upper(), format="%(asctime)s %(name)s[%(process)d] %(levelname)s %(message)s")
    srv = None
    try:
        settings = settings_from_args(ns)
        srv = RenderServer(ServerConfig.from_settings(settings))
        srv.load_volumes()
    except (ValueError, KeyError, RuntimeError, OSError) as e:  # a bad --volume: readers.VolumeError names it
        log.error("cannot start: %s", e)
        if srv is not None:
            srv.store.close()  # the volumes loaded before the bad one
        return 2
    try:
        asyncio.run(srv.serve_forever())
    except RuntimeError as e:
        log.error("%s", e)
        srv.store.close()
        return 2
    return 0
