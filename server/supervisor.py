"""The render workers' lives: fork, READY, job timers, reaping, replacement.

Why fork, and why from the parent: the volumes are mapped MAP_SHARED before the fork, so
every worker sees the same physical pages (total = one copy of each volume + per-worker
derived arrays and frame buffers; see ``STATUS {memory: true}``); the parent runs no
numba kernel, so no numba thread pool exists at fork time (forking a process whose
thread pool is running is unsafe); the parent also starts no threads at all (child reaping
polls ``waitpid(WNOHANG)`` from the loop rather than using an executor thread).  After the
fork the child closes every inherited socket (:func:`after_fork`).

Staggered start: the first worker warms up alone (compiling any kernel whose numba cache
is stale and writing the cache); the others are forked when it is ready and then load the
kernels from the cache in well under a second, instead of W processes compiling the same
kernels at once on the same cores.  The same holds for a volume uploaded at run time whose
dtype no worker has warmed up for: one worker (the pioneer) maps it and warms up alone, the
others get it when the pioneer answers, and meanwhile they keep rendering the other volumes
(a request for the new volume waits for a worker that has it: ``Worker.volumes``).

Failures: a worker that dies (its channel reaches EOF) is reaped and replaced, and the
scheduler decides about the request it was rendering (retried once).  A job running past
its limit (``render_timeout``, or ``calibration_timeout`` for a calibrate job) gets its
worker killed and replaced.  Three crashes within 10 s back the respawn off (a broken
install must not spin the CPU).
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import logging
import os
import signal
import socket
import threading
import time
from dataclasses import dataclass, field

from . import worker
from .protocol import Message, MsgType, ProtocolError, frames, read_message

log = logging.getLogger("permweb.render_server")


@dataclass(eq=False)
class Worker:
    wid: int
    pid: int
    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    state: str = "starting"  # starting | idle | busy | dead
    request: object | None = None  # the scheduler's Request being rendered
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
    volumes: set = field(default_factory=set)  # names mapped at fork or sent ADD_VOLUME on this channel

    def info(self) -> dict:
        return {"id": self.wid, "pid": self.pid, "state": self.state, "jobs": self.jobs, "pending_control": self.control,
                "busy_s": round(self.busy_s, 3), "warmup_ms": self.warmup_ms, "threads": self.threads,
                "job_types": list(self.job_types), "age_s": round(time.time() - self.spawned, 1),
                "volumes": sorted(self.volumes)}


class Supervisor:
    """The workers of one render server.  ``scheduler`` (set by the render server) is told
    when a worker is free (``pump``), a job is back (``job_done``), a job ran out of time
    (``job_timed_out``) or a worker died with a request (``worker_lost``)."""

    def __init__(self, settings, store, stats: collections.Counter, cores: int, spawn_task):
        self.settings, self.store, self.stats, self.cores = settings, store, stats, cores
        self.workers: dict[int, Worker] = {}
        self.scheduler = None
        self.closing = False
        self.unspawned = 0
        self._wid = itertools.count(1)
        self._crash_times: collections.deque[float] = collections.deque(maxlen=10)
        self._task = spawn_task  # runs a coroutine as a task the render server cancels at stop
        self.warmed: set[str] = set()  # dtypes the workers have warmed up for (numba's cache is filled)
        self._pioneers: dict[str, tuple[int, dict]] = {}  # volume -> (worker id, descriptor) warming up alone

    # ---- spawn --------------------------------------------------------------------------

    async def start(self) -> None:
        self.unspawned = self.settings.workers - 1
        self.warmed = {sv.dtype for sv in self.store.volumes.values()}
        await self.spawn()
        self._task(self._reaper())

    async def spawn(self) -> Worker:
        parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        wid = next(self._wid)
        threads = self.settings.numba_threads or max(1, self.cores // self.settings.workers)
        if threading.active_count() > 1:
            log.warning("forking with %d threads alive; locks they hold would stay locked in the worker",
                        threading.active_count())
        forked = {name: sv.shm.name for name, sv in self.store.volumes.items()}
        pid = os.fork()
        if pid == 0:  # the child: never returns
            parent_sock.close()
            after_fork({child_sock.fileno()})
            worker.run(child_sock, self.store.volumes, threads, self.settings.warmup, bricks=self.settings.split != "frames")
        child_sock.close()
        reader, writer = await asyncio.open_unix_connection(sock=parent_sock, limit=1 << 20)
        w = Worker(wid, pid, reader, writer, volumes=set(forked))
        self.workers[wid] = w
        self.stats["spawned"] += 1
        # volumes added or dropped between the fork and now never reached this worker
        for name, shm_name in forked.items():
            if self.store.volumes.get(name) is None or self.store[name].shm.name != shm_name:
                self.control(w, MsgType.DROP_VOLUME, {"name": name})
        for name, sv in self.store.volumes.items():
            if forked.get(name) != sv.shm.name:
                self.control(w, MsgType.ADD_VOLUME, sv.descriptor())
        self._task(self._worker_loop(w))
        log.info("worker %d forked: pid %d", wid, pid)
        return w

    def control(self, w: Worker, mtype: MsgType, header: dict) -> None:
        """An ADD_VOLUME / DROP_VOLUME on a worker's channel (ordered with its jobs)."""
        if w.state == "dead":
            return
        w.control += 1
        if mtype == MsgType.ADD_VOLUME:
            w.volumes.add(header["name"])
        elif mtype == MsgType.DROP_VOLUME:
            w.volumes.discard(header["name"])
            self._pioneers.pop(header["name"], None)
        w.writer.writelines(frames(mtype, header))

    def broadcast(self, mtype: MsgType, header: dict) -> None:
        for w in list(self.workers.values()):
            self.control(w, mtype, header)

    def add_volume(self, desc: dict) -> None:
        """Send a newly registered volume (its ``SharedVolume.descriptor()``) to the workers:
        to all at once if they have warmed up for its dtype, else to one pioneer first."""
        live = [w for w in self.workers.values() if w.state != "dead"]
        if not self.settings.warmup or desc["dtype"] in self.warmed or len(live) < 2:
            self.warmed.add(desc["dtype"])
            self.broadcast(MsgType.ADD_VOLUME, desc)
            return
        pioneer = min(live, key=lambda w: (w.state != "idle", w.control, w.wid))
        self._pioneers[desc["name"]] = (pioneer.wid, desc)
        log.info("volume %s: dtype %s is new to the workers; worker %d warms up for it first",
                 desc["name"], desc["dtype"], pioneer.wid)
        self.control(pioneer, MsgType.ADD_VOLUME, desc)

    @staticmethod
    def holds(w: Worker, name) -> bool:
        """Whether a job for volume ``name`` can go to ``w`` (it was sent the volume)."""
        return name in w.volumes

    def _release(self, w: Worker, name, shm=None) -> None:
        """The pioneer ``w`` of ``name`` answered (for block ``shm``) or died: every other
        worker gets the volume."""
        wid, desc = self._pioneers.get(name, (None, None))
        if wid != w.wid or shm not in (None, desc["shm"]):
            return
        del self._pioneers[name]
        self.warmed.add(desc["dtype"])
        if self._still_loaded(name, desc["shm"]):
            for other in list(self.workers.values()):
                if name not in other.volumes:
                    self.control(other, MsgType.ADD_VOLUME, desc)

    # ---- jobs ---------------------------------------------------------------------------

    def idle(self) -> list[Worker]:
        # in worker-id order, so brick i tends to land on the same worker (its brick cache)
        return sorted((w for w in self.workers.values() if w.state == "idle" and not w.control), key=lambda w: w.wid)

    def busy(self) -> int:
        return sum(1 for w in self.workers.values() if w.state == "busy")

    def start_job(self, w: Worker, req, job: dict) -> None:
        w.state, w.request, w.job_started, w.timed_out = "busy", req, time.perf_counter(), False
        w.attempt = req.attempts
        w.writer.writelines(frames(MsgType.JOB, job))
        limit = self.settings.calibration_timeout if job.get("job") == "calibrate" else self.settings.render_timeout
        w.timer = asyncio.get_running_loop().call_later(limit, self._on_timeout, w, limit)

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
            w.threads = m.header.get("threads", w.threads)
        self.scheduler.job_done(req, w.attempt, m, dt)

    def _on_timeout(self, w: Worker, limit: float) -> None:
        w.timed_out = True
        self.stats["timeouts"] += 1
        self.scheduler.job_timed_out(w.request, limit)
        log.warning("worker %d (pid %d) exceeded %.1f s: killing it", w.wid, w.pid, limit)
        kill(w.pid)

    # ---- the channel, death and replacement ----------------------------------------------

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
                    self.scheduler.pump()
                    while self.unspawned > 0 and not self.closing:
                        self.unspawned -= 1
                        await self.spawn()
                elif m.type in (MsgType.DONE, MsgType.FAIL):
                    self._job_finished(w, m)
                elif m.type in (MsgType.VOLUME_ADDED, MsgType.VOLUME_DROPPED):
                    w.control = max(0, w.control - 1)
                    if m.type == MsgType.VOLUME_ADDED:
                        self._release(w, m.header.get("name"), m.header.get("shm"))
                    if m.header.get("missing") and not self._still_loaded(m.header.get("name"), m.header.get("shm")):
                        log.info("worker %d: volume %s was dropped before it could map it", w.wid, m.header.get("name"))
                    elif m.header.get("missing") or m.header.get("error"):
                        log.error("worker %d could not map volume %s (%s): replacing it", w.wid, m.header.get("name"),
                                  m.header.get("error", "block missing"))
                        kill(w.pid)  # its replacement inherits the block at fork
                    self.scheduler.pump()
                else:
                    log.warning("worker %d sent unexpected %s", w.wid, m.type.name)
        except (ProtocolError, ConnectionError, OSError) as e:
            log.warning("worker %d channel error: %s", w.wid, e)
        await self._worker_exited(w)

    def _still_loaded(self, name, shm_name) -> bool:
        """Whether ``name`` is still registered with block ``shm_name`` (then a worker that
        cannot map it is broken; otherwise the volume was dropped meanwhile: benign)."""
        sv = self.store.volumes.get(name) if isinstance(name, str) else None
        return sv is not None and (shm_name is None or sv.shm.name == shm_name)

    async def _worker_exited(self, w: Worker) -> None:
        was_ready = w.state != "starting"
        w.state = "dead"
        self.workers.pop(w.wid, None)
        if w.timer:
            w.timer.cancel()
        w.writer.close()
        status = await reap(w.pid)
        req, w.request = w.request, None
        for name in [n for n, (wid, _) in self._pioneers.items() if wid == w.wid]:
            self._release(w, name)  # the others warm up themselves (the replacement maps it at fork)
        if not self.closing:
            self.stats["crashed"] += 1
            self._crash_times.append(time.monotonic())
            log.warning("worker %d (pid %d) exited: %s%s", w.wid, w.pid, describe_status(status),
                        "" if was_ready else " during warm-up")
        if req is not None:
            self.scheduler.worker_lost(req, w.timed_out, describe_status(status))
        if not self.closing:
            await self._respawn_delay()
            if not self.closing:
                await self.spawn()
        self.scheduler.pump()

    async def _respawn_delay(self) -> None:
        now = time.monotonic()
        recent = sum(1 for t in self._crash_times if now - t < 10.0)
        if recent >= 3:  # crash loop: back off so a broken install does not spin the CPU
            await asyncio.sleep(min(5.0, 0.25 * 2 ** (recent - 3)))

    async def _reaper(self) -> None:
        """Belt and braces: notice a worker that died without its channel reporting EOF."""
        while not self.closing:
            await asyncio.sleep(1.0)
            for w in list(self.workers.values()):
                try:
                    done, _ = os.waitpid(w.pid, os.WNOHANG)
                except ChildProcessError:
                    done = w.pid
                if done:
                    w.writer.close()  # the worker loop sees EOF and replaces it

    async def stop(self) -> None:
        """EOF on every channel (the workers exit), 3 s grace, then SIGKILL."""
        self.closing = True
        for w in list(self.workers.values()):
            w.writer.close()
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
                kill(w.pid)


# ---- processes ---------------------------------------------------------------------------


def after_fork(keep_fds: set[int]) -> None:
    """In a forked child (worker or reader helper): drop what belongs to the parent's event
    loop and its clients.

    The child inherits copies of every socket the parent has open (listening sockets,
    client connections, the other workers' channels, the event loop's epoll and self-pipe).
    Holding a client's socket open would hide the client's EOF from the parent, and holding
    another worker's channel would hide that worker's death, so every inherited socket,
    pipe and anonymous inode except ``keep_fds`` is closed.  Regular files and the
    /dev/shm blocks stay (mmap keeps its own descriptor).  The child never returns to the
    parent's event loop: it leaves with ``os._exit``.
    """
    try:
        signal.set_wakeup_fd(-1)
    except (ValueError, OSError):
        pass
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    # Ctrl-C in a terminal reaches the whole process group; the parent shuts workers down.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        if fd <= 2 or fd in keep_fds:
            continue
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(("socket:", "pipe:", "anon_inode:")):
            try:
                os.close(fd)
            except OSError:
                pass


async def reap(pid: int, timeout: float = 5.0) -> int | None:
    """The child's wait status (polled from the loop: the parent keeps no threads); SIGKILL
    after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            return None
        if done:
            return status
        if time.monotonic() > deadline:
            kill(pid)
            deadline = time.monotonic() + timeout
        await asyncio.sleep(0.01)


def kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def describe_status(status: int | None) -> str:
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
