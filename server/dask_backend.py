"""The render server on a Dask cluster (``permweb serve --dask tcp://HOST:8786``).

Stands in for :class:`server.supervisor.Supervisor` when ``Settings.dask_scheduler`` is set
(server/render_server.py picks one; without the setting this module - and Dask - is never
imported).  The scheduler (server/scheduler.py) keeps its queue, admission, quality=auto
and retries unchanged and sees ``settings.workers`` *slots* - frames in flight - instead of
forked processes; a job given to a slot runs in a thread of this process against the
cluster through :class:`server.distributed.DaskRenderer`:

  frame      every brick on the worker holding it, the k-d tree merge (cluster or client
             side, ``dask_merge``), then the image is encoded here
  calibrate  renderer.quality.calibrate with every frame rendered on the cluster, so the
             quality=auto table times what the cluster does

Volumes: each one in the store is bricked and scattered when the cluster is first reached,
an upload when the ingest announces it (ADD_VOLUME), a deleted one released (DROP_VOLUME).
A scheduler that cannot be reached, or has no workers: the job fails with
``worker_crashed`` - HTTP 503 in the web tier - at once, STATUS reports ``ready: 0``
(/health/render: starting), and the next job tries again (re-scattering what the cluster
lost).  The Dask client's own threads live in this process: the render server forks no
render worker in this mode.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from .protocol import ErrorCode, Message, MsgType, error_header
from .replies import frame_header

log = logging.getLogger("permweb.render_server")

JOB_TYPES = ("calibrate", "frame")


@dataclass(eq=False)
class Slot:
    """One frame in flight on the cluster (the scheduler's view of a 'worker')."""

    wid: int
    pid: int = field(default_factory=os.getpid)
    state: str = "idle"  # idle | busy
    request: object | None = None
    attempt: int = 0
    job_started: float = 0.0
    jobs: int = 0
    busy_s: float = 0.0
    control: int = 0
    threads: int | None = None
    job_types: tuple[str, ...] = JOB_TYPES

    def info(self) -> dict:
        return {"id": self.wid, "pid": self.pid, "state": self.state, "jobs": self.jobs, "pending_control": 0,
                "busy_s": round(self.busy_s, 3), "warmup_ms": None, "threads": self.threads,
                "job_types": list(self.job_types), "age_s": None, "kind": "dask-slot"}


class DaskSupervisor:
    """The Supervisor interface (start, idle, holds, busy, start_job, broadcast, add_volume, stop) over a Dask cluster."""

    def __init__(self, settings, store, stats: collections.Counter, cores: int, spawn_task):
        self.settings, self.store, self.stats, self.cores = settings, store, stats, cores
        self.workers = {i: Slot(i) for i in range(1, settings.workers + 1)}
        self.scheduler = None
        self.closing = False
        self.unspawned = 0
        self._task = spawn_task
        self._pool = ThreadPoolExecutor(settings.workers + 1, thread_name_prefix="permweb-dask")
        self._lock = threading.Lock()
        self._client = None
        self._renderer = None
        self._placed: dict[str, str] = {}  # volume name -> the shm block placed (a re-upload is placed anew)
        self._warmed: dict[str, set] = {}  # worker address -> dtypes it has warmed up for
        self._dtypes: dict[str, str] = {}  # volume name placed -> its dtype (what a new worker warms up for)
        self._connecting = threading.Lock()  # one (re)connection at a time: the monitor's
        self._warming = threading.Lock()
        self._volume_locks: dict[str, threading.Lock] = {}  # one placement of a volume at a time
        self.cluster: dict = {"scheduler": settings.dask_scheduler, "reachable": False, "workers": 0}

    # ---- the cluster --------------------------------------------------------------------

    def _connect(self, reconnect: bool = False):
        """The DaskRenderer on the live client.  Only the monitor (and start-up) pass
        ``reconnect``: they make the client (again, after the cluster went), which can take
        ``dask_connect_timeout``.  A job never waits for that: with no live client, or while
        the monitor knows the cluster is unreachable, it gets ClusterUnavailable at once."""
        from .distributed import ClusterUnavailable, DaskRenderer

        if not reconnect:
            dr = self._renderer
            if dr is None or not self.cluster.get("reachable"):
                raise ClusterUnavailable(f"the Dask scheduler at {self.settings.dask_scheduler} is unreachable: "
                                         f"{self.cluster.get('error', 'not connected')}")
            return dr
        from distributed import Client

        with self._connecting:
            c = self._client
            if c is not None and c.status not in ("running", "connecting"):
                with self._lock:
                    self._drop_client()
                c = None
            if c is None:
                try:
                    c = Client(self.settings.dask_scheduler, timeout=self.settings.dask_connect_timeout,
                               set_as_default=False)
                except (OSError, TimeoutError) as e:
                    raise ClusterUnavailable(f"cannot reach the Dask scheduler at {self.settings.dask_scheduler}: {e}") from e
                with self._lock:
                    self._client = c
                    self._renderer = DaskRenderer.from_settings(c, self.settings)
                    self._placed.clear()
                    self._warmed.clear()
                log.info("connected to the Dask scheduler %s: %d workers", self.settings.dask_scheduler,
                         len(c.nthreads()))
            return self._renderer

    def _drop_client(self) -> None:
        c, self._client, self._renderer = self._client, None, None
        self._placed.clear()
        if c is not None:
            try:
                c.close(timeout=2)
            except Exception:  # noqa: BLE001 - it is gone already
                pass

    def _warm(self, dr, ws: list[str], dtypes) -> None:
        """Every worker of ``ws`` warmed up for ``dtypes`` (server.dask_tasks.warm_up), like a
        forked worker before its first frame - a worker the nanny restarted included (a new
        address), so no frame compiles kernels inside its timeout."""
        with self._warming:
            for dt in dtypes:
                cold = [w for w in ws if dt not in self._warmed.get(w, ())]
                if cold:
                    ms = dr.warm_up([dt], workers=cold)
                    for w in cold:
                        self._warmed.setdefault(w, set()).add(dt)
                    log.info("Dask workers warmed up for %s: %s ms", dt, ", ".join(f"{v:.0f}" for v in ms.values()))

    def _renderer_for(self, name: str, reconnect: bool = False):
        """The renderer with ``name`` placed on the cluster (placed now if it is not).  The
        scatter holds only this volume's lock: frames of the other volumes go on."""
        from .distributed import ClusterUnavailable

        dr = self._connect(reconnect)
        try:
            ws = dr.workers()
        except ClusterUnavailable as e:
            self.cluster.update(reachable=False, workers=0, error=str(e))
            raise
        self.cluster.update(reachable=True, workers=len(ws))
        sv = self.store[name]
        self._warm(dr, ws, {sv.dtype} | set(self._dtypes.values()))
        with self._lock:
            vlock = self._volume_locks.setdefault(name, threading.Lock())
        with vlock:
            if self._placed.get(name) != sv.shm.name:
                t0 = time.perf_counter()
                pl = dr.add_volume(sv.volume())
                with self._lock:
                    if self._renderer is dr:
                        self._placed[name] = sv.shm.name
                        self._dtypes[name] = sv.dtype
                log.info("volume %s: %d bricks scattered to %d Dask workers in %.0f ms", name, len(pl.bricks), len(ws),
                         (time.perf_counter() - t0) * 1e3)
        return dr

    async def start(self) -> None:
        self._task(self._monitor())
        loop = asyncio.get_running_loop()
        for name in self.store.names():  # place what was loaded at start-up (if the cluster is there)
            try:
                await loop.run_in_executor(self._pool, self._renderer_for, name, True)
            except Exception as e:  # noqa: BLE001 - the first frame tries again
                log.warning("volume %s not placed on the cluster yet: %s", name, e)
                break

    async def _monitor(self) -> None:
        """STATUS's view of the cluster, refreshed every 2 s (ready: 0 while it is gone), and
        the only place a lost client is made again (a job never waits for a connection)."""
        loop = asyncio.get_running_loop()
        while not self.closing:
            try:
                n = await loop.run_in_executor(self._pool, lambda: len(self._connect(reconnect=True).workers()))
                self.cluster.update(reachable=True, workers=n)
            except Exception as e:  # noqa: BLE001
                self.cluster.update(reachable=False, workers=0, error=str(e))
            await asyncio.sleep(2.0)

    def ready(self) -> int:
        return len(self.workers) if self.cluster.get("reachable") and self.cluster.get("workers") else 0

    def status(self) -> dict:
        st = dict(self.cluster)
        dr = self._renderer
        if dr is not None:
            st["placements"] = {n: {"bricks": len(p.bricks), "grid": list(p.grid),
                                    "holders": [b.holders for b in p.bricks]} for n, p in dr._placements.items()}
            st.update(dr.stats)
        return st

    # ---- volumes ------------------------------------------------------------------------

    def broadcast(self, mtype: MsgType, header: dict) -> None:
        name = header.get("name")
        if mtype == MsgType.ADD_VOLUME:
            self._task(self._place(name))
        elif mtype == MsgType.DROP_VOLUME:
            self._pool.submit(self._forget, name)

    def add_volume(self, desc: dict) -> None:
        self.broadcast(MsgType.ADD_VOLUME, desc)

    @staticmethod
    def holds(w: Slot, name) -> bool:
        return True  # every slot reaches the whole cluster

    async def _place(self, name) -> None:
        try:
            await asyncio.get_running_loop().run_in_executor(self._pool, self._renderer_for, name)
        except Exception as e:  # noqa: BLE001 - its first frame places it (or answers 503)
            log.warning("uploaded volume %s not placed yet: %s", name, e)

    def _forget(self, name) -> None:
        with self._lock:
            self._placed.pop(name, None)
            self._dtypes.pop(name, None)
            dr = self._renderer
        if dr is not None:
            dr.drop_volume(name)

    # ---- jobs ---------------------------------------------------------------------------

    def idle(self) -> list[Slot]:
        return [w for w in self.workers.values() if w.state == "idle"]

    def busy(self) -> int:
        return sum(1 for w in self.workers.values() if w.state == "busy")

    def start_job(self, w: Slot, req, job: dict) -> None:
        w.state, w.request, w.job_started, w.attempt = "busy", req, time.perf_counter(), req.attempts
        self._task(self._run(w, job))

    async def _run(self, w: Slot, job: dict) -> None:
        m = await asyncio.get_running_loop().run_in_executor(self._pool, self._job, job)
        req, w.request = w.request, None
        dt = time.perf_counter() - w.job_started
        w.busy_s += dt
        w.jobs += 1
        w.state = "idle"
        if m.type == MsgType.FAIL and m.header.get("code") == ErrorCode.WORKER_CRASHED.value:
            self.stats["cluster_unavailable"] += 1
        self.scheduler.job_done(req, w.attempt, m, dt)

    def _job(self, job: dict) -> Message:
        """One job against the cluster, in a pool thread: DONE or FAIL, never raises."""
        from .distributed import ClusterUnavailable, WorkerLost
        from .worker import JobError, _calibrate, _volume_and_params

        try:
            name = job.get("volume")
            volume, params = _volume_and_params({name: self.store[name].volume()} if name in self.store else {}, job)
            dr = self._renderer_for(name)
            if job.get("job") == "calibrate":
                table = _calibrate(volume, params, job, 1, render_fn=lambda v, p: dr.render(v.name, p))
                return Message(MsgType.DONE, {"id": job.get("id"), "job": "calibrate", "pid": os.getpid(), "threads": 1,
                                              "calibration": table})
            return self._frame(dr, name, params, job)
        except JobError as e:
            return Message(MsgType.FAIL, {"id": job.get("id"), **error_header(e.code, str(e), **e.extra)})
        except (ClusterUnavailable, WorkerLost) as e:
            self.cluster.update(reachable=False, workers=0, error=str(e))
            return Message(MsgType.FAIL, {"id": job.get("id"), **error_header(
                ErrorCode.WORKER_CRASHED, f"the Dask cluster at {self.settings.dask_scheduler} cannot render now: {e}")})
        except TimeoutError as e:
            return Message(MsgType.FAIL, {"id": job.get("id"), **error_header(ErrorCode.TIMEOUT, str(e))})
        except Exception as e:  # noqa: BLE001 - a failed render must not take the server down
            log.exception("Dask job failed")
            return Message(MsgType.FAIL, {"id": job.get("id"), **error_header(ErrorCode.RENDER_ERROR,
                                                                              f"{type(e).__name__}: {e}")})

    def _frame(self, dr, name: str, params, job: dict) -> Message:
        from renderer.image import encode

        from .worker import JobError

        t0 = time.perf_counter()
        try:
            res = dr.render(name, params)
        except (ValueError, TypeError) as e:
            raise JobError(ErrorCode.BAD_PARAMS, str(e)) from None
        t1 = time.perf_counter()
        fmt = job.get("format", "png")
        try:
            data = encode(res.image, fmt, job.get("size"), grey=res.grey)
        except ValueError as e:
            raise JobError(ErrorCode.BAD_PARAMS, str(e)) from None
        t2 = time.perf_counter()
        i = res.info
        header = frame_header("frame", id=job.get("id"), threads=1, render_ms=i["frame_ms"], frame_ms=(t1 - t0) * 1e3,
                              encode_ms=(t2 - t1) * 1e3, stages=res.stages, image_shape=res.image.shape, grey=res.grey,
                              fmt=fmt, nbytes=len(data), bricks=i["bricks"], dask_workers=i["workers"], merge=i["merge"],
                              bytes_to_client=i["bytes_to_client"], spread=round(i["spread"], 3),
                              dask_attempts=i["attempts"])
        return Message(MsgType.DONE, header, data)

    async def stop(self) -> None:
        self.closing = True
        await asyncio.get_running_loop().run_in_executor(None, self._drop_client)
        self._pool.shutdown(wait=False, cancel_futures=True)
