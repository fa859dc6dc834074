"""Requests, the queue, admission and dispatch: which worker renders what, when.

Scheduling - whole frames vs bricks.  A request is dispatched when a worker is idle.  With
``split="auto"`` the policy (:func:`split_count`) cuts a request into brick tasks across
all idle workers when no other request is waiting (renderer.bricks: each worker renders
one brick of the shared volume, the parent merges the subframes in a binary tree and
encodes); whenever requests are waiting, each worker renders one whole frame, which
maximises throughput (no merge, no per-brick ghost-region PPS, no subframe traffic) and
treats every request alike.  The default is ``split="frames"``: the lone request instead
gets all cores through its job's numba thread count (``threads = cores // busy workers``,
the same shared-memory parallelism inside one worker), which measured faster on the 2-core
development host (docs/service-measurements.md).  Bricks pay off when one frame's work is large
against the merge and per-brick overheads (large volumes, many workers);
``PERMWEB_SPLIT=auto`` turns them on.

Admission control: at most ``queue_length`` requests wait (plus one in flight per
worker); a request beyond that gets BUSY at once with a Retry-After estimate from the
recent frame times.  A client that closes its connection while its request waits is
dropped from the queue (counted in ``stats.dropped``) and never rendered; if it goes
while its frame is being rendered the result is discarded (``stats.abandoned``).

Failures: a job that raises in a worker is answered with ERROR and the worker carries on;
a request whose worker died is retried once on another worker (then ERROR
worker_crashed) - a second crash on the same request suggests the request itself kills
workers.  quality=auto: see server/calibrations.py.
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import logging
import math
import time
from dataclasses import dataclass, field

from .calibrations import Calibrations
from .protocol import ErrorCode, Message, MsgType, error
from .replies import decode_brick, frame_header
from .scene import params_from_json, scene_key

log = logging.getLogger("permweb.render_server")

#: Formats the render server produces (the web API offers png and gif).
SERVER_FORMATS = ("png", "gif", "npy")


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
    calibrated: bool = False  # this request ran its scene's calibration (then its frame)
    choice: dict | None = None  # the setting the parent chose from the table
    scene_params: dict | None = None  # the params as asked (before a chosen setting overrides the knobs)
    block: str | None = None  # the volume's shm block when its calibration was dispatched

    def client_gone(self) -> bool:
        return self.gone or (self.reader is not None and self.reader.at_eof())

    def answer(self, m: Message) -> None:
        if not self.future.done():
            self.future.set_result(m)


class Scheduler:
    def __init__(self, settings, store, stats: collections.Counter, supervisor, calibrations: Calibrations, cores: int):
        self.settings, self.store, self.stats = settings, store, stats
        self.supervisor, self.calibrations, self.cores = supervisor, calibrations, cores
        self.queue: collections.deque[Request] = collections.deque()
        self.avg_frame_s = 0.5
        self.closing = False
        self._ids = itertools.count(1)
        self._volumes: dict = {}  # name -> Volume over the shared block, for merges in the parent

    # ---- admission ----------------------------------------------------------------------

    def validate(self, h: dict) -> dict | Message:
        """The RENDER header checked here, before it takes a queue slot (the web tier has
        validated it already; this guards other clients).  ERROR replies name the field."""
        name = h.get("volume")
        if name not in self.store:
            return unknown_volume(name, self.store.names())
        fmt = h.get("format", "png")
        if fmt not in SERVER_FORMATS:
            return error(ErrorCode.BAD_PARAMS, f"format must be one of {', '.join(SERVER_FORMATS)}, got {fmt!r}",
                         field="format", allowed=list(SERVER_FORMATS))
        size = h.get("size")
        if size is not None and not (isinstance(size, int) and 16 <= size <= self.settings.max_size):
            return error(ErrorCode.BAD_PARAMS, f"size must be an integer in [16, {self.settings.max_size}], got {size!r}",
                         field="size")
        params = h.get("params") or {}
        if not isinstance(params, dict):
            return error(ErrorCode.BAD_PARAMS, "params must be an object", field="params")
        try:
            params_from_json(params, self.store[name].stats)
        except (TypeError, ValueError) as e:
            msg = str(e)
            fld = next((k for k in params if msg.startswith(k) or f"'{k}'" in msg), None)
            return error(ErrorCode.BAD_PARAMS, msg, field=fld)
        out = {"volume": name, "params": params, "format": fmt, "size": size}
        q = h.get("quality")
        if q is not None:
            b = q.get("budget_ms") if isinstance(q, dict) else None
            if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0:
                return error(ErrorCode.BAD_PARAMS, f"quality.budget_ms must be a number > 0 (milliseconds), got {b!r}",
                             field="budget_ms")
            out["quality"] = {"budget_ms": float(b)}
        return out

    def retry_after(self) -> int:
        waiting = len(self.queue) + self.supervisor.busy()
        return max(1, math.ceil(waiting * self.avg_frame_s / max(1, len(self.supervisor.workers))))

    def admit(self, header: dict, reader, kind: str = "render") -> Request | Message:
        """A queued Request, or the reply that refuses it (ERROR, BUSY, a cached table)."""
        self.stats["requests" if kind == "render" else "quality_requests"] += 1
        v = self.validate(header if kind == "render" else {**header, "format": "png", "quality": None})
        if isinstance(v, Message):
            self.stats["invalid"] += 1
            return v
        if self.closing:
            return Message(MsgType.BUSY, {"retry_after": 5, "message": "render server is shutting down"})
        if len(self.queue) >= self.settings.queue_length and not (self.supervisor.idle() and not self.queue):
            self.stats["busy"] += 1
            return Message(MsgType.BUSY, {
                "retry_after": self.retry_after(), "queued": len(self.queue), "capacity": self.settings.queue_length,
                "message": f"render queue full ({len(self.queue)} waiting for {len(self.supervisor.workers)} workers)"})
        req = Request(next(self._ids), v, reader, asyncio.get_running_loop().create_future(), kind=kind)
        if kind == "quality" or "quality" in v:
            req.qkey, req.scene_params = scene_key(v["volume"], v["params"]), v["params"]
            req.budget_ms = v.get("quality", {}).get("budget_ms")
            table = self.calibrations.get(req.qkey)
            if kind == "quality" and table is not None:  # no queue slot needed
                return Message(MsgType.QUALITY_REPLY, {**table, "cached": True})
        self.queue.append(req)
        self.pump()
        return req

    def withdraw(self, req: Request) -> None:
        """The client went away before its answer: drop it if still queued (a request in
        flight finishes and is counted as abandoned)."""
        req.gone = True
        if req in self.queue:
            self.queue.remove(req)
            self.stats["dropped"] += 1
            log.info("request %d dropped: client went away while queued", req.id)
            req.answer(error(ErrorCode.GONE, "client went away"))

    # ---- dispatch -----------------------------------------------------------------------

    def _next_request(self, idle: list) -> tuple[Request, list] | None:
        """The first waiting request that can go now, and the idle workers that can take it:
        one whose scene is being calibrated by another request waits for that table, and one
        whose volume no idle worker holds yet (a pioneer is warming up for its dtype:
        server.supervisor) waits for such a worker; the others pass them."""
        for req in self.queue:
            if req.qkey is not None and not req.client_gone() and self.calibrations.waiting(req.qkey):
                continue
            name = req.header.get("volume")
            ws = [w for w in idle if self.supervisor.holds(w, name)]
            if ws or req.client_gone() or name not in self.store.volumes:
                return req, ws
        return None

    def pump(self) -> None:
        """Hand waiting requests to idle workers (called whenever either changes)."""
        while self.queue and not self.closing:
            idle = self.supervisor.idle()
            if not idle:
                return
            picked = self._next_request(idle)
            if picked is None:
                return
            req, idle = picked
            self.queue.remove(req)
            if req.client_gone():
                req.gone = True
                self.stats["dropped"] += 1
                req.answer(error(ErrorCode.GONE, "client went away"))
                continue
            sv = self.store.volumes.get(req.header.get("volume"))
            if sv is None:  # deleted after this request was retried (a crash): as if it had been queued
                req.answer(volume_deleted(req.header.get("volume")))
                continue
            spec = None
            if req.qkey is not None:
                table = self.calibrations.get(req.qkey)
                if table is not None:
                    if req.kind == "quality":
                        req.answer(Message(MsgType.QUALITY_REPLY, {**table, "cached": True}))
                        continue
                    req.choice, params = self.calibrations.choose(table, req.budget_ms, req.scene_params)
                    req.header = {**req.header, "params": params}
                else:
                    req.calibrating, req.block = True, sv.shm.name
                    spec = self.calibrations.begin(req.qkey)
            can_brick = self.settings.split == "auto" and all("brick" in w.job_types for w in idle) and spec is None
            n = split_count(len(idle), len(self.queue), can_brick)
            req.parts, req.results = n, []
            req.attempts += 1
            req.t_dispatched = req.t_dispatched or time.perf_counter()
            threads = self.settings.numba_threads or max(1, self.cores // (self.supervisor.busy() + n))
            for w, job in zip(idle[:n], self._jobs_for(req, n, threads, spec)):
                self.supervisor.start_job(w, req, job)

    @staticmethod
    def _jobs_for(req: Request, n: int, threads: int, spec: dict | None) -> list[dict]:
        h = req.header
        base = {"id": req.id, "volume": h["volume"], "params": h["params"], "threads": threads}
        if spec is not None:
            return [{"job": "calibrate", **base, "calibrate": spec}]
        if n == 1:
            return [{"job": "frame", **base, "format": h["format"], "size": h.get("size")}]
        # bricks: every worker plans the same decomposition and renders part i
        return [{"job": "brick", **base, "parts": n, "part": i} for i in range(n)]

    # ---- jobs back ----------------------------------------------------------------------

    def job_done(self, req: Request | None, attempt: int, m: Message, dt: float) -> None:
        """A worker answered a job of ``req`` (DONE or FAIL) after ``dt`` seconds."""
        if m.type == MsgType.DONE:
            self.avg_frame_s = 0.8 * self.avg_frame_s + 0.2 * dt
        current = req is not None and attempt == req.attempts  # (a brick of an earlier, crashed attempt is ignored)
        if current and req.calibrating:
            table = m.header.get("calibration") if m.type == MsgType.DONE else None
            self._calibration_done(req, table)
            if table is not None and req.kind == "render" and not req.future.done():
                req.calibrated, req.attempts = True, 0  # its frame is a first attempt of its own
                self.queue.appendleft(req)  # its frame next, chosen from the table just made
                self.pump()
                return
        if current and not req.future.done():
            req.results.append(m)
            if len(req.results) == req.parts:
                self._complete(req)
        self.pump()

    def _calibration_done(self, req: Request, table: dict | None) -> None:
        req.calibrating = False
        sv = self.store.volumes.get(table["volume"]) if table else None
        if self.calibrations.done(req.qkey, table, current=sv is not None and sv.shm.name == req.block):
            self.stats["calibrations"] += 1

    def job_timed_out(self, req: Request | None, limit: float) -> None:
        if req is not None and not req.future.done():
            self.stats["failed"] += 1
            what = "calibrating" if req.calibrating else "rendering"
            req.answer(error(ErrorCode.TIMEOUT, f"{what} took longer than {limit:g} s; the worker was restarted"))

    def worker_lost(self, req: Request, timed_out: bool, how: str) -> None:
        """The worker rendering ``req`` died (``how``: its exit status): retry once."""
        if req.calibrating:
            self._calibration_done(req, None)  # a retry (or the next request of that scene) calibrates again
        if req.future.done() or timed_out:
            return  # a timeout has been answered already
        if req.attempts < 2 and not req.client_gone() and not self.closing:
            self.stats["retried"] += 1
            req.results.clear()
            self.queue.appendleft(req)
        else:
            self.stats["failed"] += 1
            req.answer(error(ErrorCode.WORKER_CRASHED,
                             f"the render worker died while rendering this request ({how}); it has been replaced"))

    def _complete(self, req: Request) -> None:
        """All tasks of a request are back: one frame, or bricks to merge."""
        m = req.results[0] if req.parts == 1 else self._combine_bricks(req)
        if req.client_gone():
            self.stats["abandoned"] += 1
        elif m.type == MsgType.DONE:
            self.stats["rendered"] += 1
        else:
            self.stats["failed"] += 1
        req.answer(m)

    def _combine_bricks(self, req: Request) -> Message:
        """The parallel product: merge the bricks' subframes (binary tree), finish, encode.

        Runs in the parent's event loop (numpy + Pillow, no numba): a few ms for a 256^2
        image, during which the loop does not accept; fine for the lone-request case the
        bricks are used for."""
        failed = next((m for m in req.results if m.type != MsgType.DONE), None)
        if failed is not None:
            return failed
        from renderer import bricks
        from renderer.image import encode
        from renderer.pipeline import Stage

        t0 = time.perf_counter()
        h0 = req.header
        sv = self.store.volumes.get(h0["volume"])
        params = params_from_json(h0["params"], sv.stats if sv else None)
        parts = [decode_brick(m.header, m.payload) for m in req.results]
        try:
            vol = self._parent_volume(h0["volume"])
        except KeyError:
            return volume_deleted(h0["volume"], MsgType.FAIL)
        merged = bricks.merge(parts, params, tuple(req.results[0].header["grid"]))
        image = bricks.finish(vol, params, merged)
        t1 = time.perf_counter()
        grey = all(q.grey for q in parts)
        try:
            data = encode(image, h0["format"], h0.get("size"), grey=grey)
        except ValueError as e:
            return error(ErrorCode.BAD_PARAMS, str(e), MsgType.FAIL)
        t2 = time.perf_counter()
        stages = bricks.combine_stages(parts) + [Stage("merge", "ran", (t1 - t0) * 1e3, f"binary tree of {len(parts)} subframes")]
        critical = max(q.ms for q in parts) + (t1 - t0) * 1e3  # the slowest brick, then merge + finish
        header = frame_header("bricks", threads=max(r.header.get("threads", 1) for r in req.results), render_ms=critical,
                              frame_ms=critical, encode_ms=(t2 - t1) * 1e3, stages=stages, image_shape=image.shape,
                              grey=grey, fmt=h0["format"], nbytes=len(data), bricks=len(parts),
                              bricks_ms=[q.ms for q in parts])
        return Message(MsgType.DONE, header, data)

    def _parent_volume(self, name: str):
        """A Volume over the shared block for merge/finish in the parent (stats only)."""
        v = self._volumes.get(name)
        if v is None:
            v = self._volumes[name] = self.store[name].volume()
        return v

    def reply(self, req: Request) -> Message:
        """What the client of a finished request is sent."""
        res: Message = req.future.result()
        if res.type == MsgType.QUALITY_REPLY:  # a table that was cached by the time the request was dispatched
            return res
        if res.type == MsgType.DONE and req.kind == "quality":
            return Message(MsgType.QUALITY_REPLY, {**res.header["calibration"], "cached": False})
        if res.type != MsgType.DONE:
            return Message(MsgType.ERROR, res.header)
        now = time.perf_counter()
        h = dict(res.header)
        if req.choice is not None:
            h["quality"], h["calibrated"] = req.choice, req.calibrated
        h.update(queue_ms=round(((req.t_dispatched or now) - req.t_arrived) * 1e3, 3),
                 server_ms=round((now - req.t_arrived) * 1e3, 3), workers=req.parts,
                 worker_pids=[r.header.get("pid") for r in req.results], attempts=req.attempts,
                 workers_total=len(self.supervisor.workers))
        return Message(MsgType.IMAGE, h, res.payload)

    # ---- volumes going, shutting down ----------------------------------------------------

    def drop_volume(self, name: str) -> int:
        """Fail the queued requests of a deleted volume; how many there were."""
        self._volumes.pop(name, None)
        self.calibrations.drop_volume(name)
        failed = [r for r in self.queue if r.header.get("volume") == name]
        for req in failed:
            self.queue.remove(req)
            req.answer(volume_deleted(name))
        return len(failed)

    def close(self) -> None:
        self.closing = True
        while self.queue:
            self.queue.popleft().answer(error(ErrorCode.SHUTTING_DOWN, "render server is shutting down"))


def unknown_volume(name, loaded: list[str]) -> Message:
    return error(ErrorCode.UNKNOWN_VOLUME, f"unknown volume {name!r}; loaded: {', '.join(loaded)}", field="volume",
                 allowed=loaded)


def volume_deleted(name, msg_type: MsgType = MsgType.ERROR) -> Message:
    return error(ErrorCode.VOLUME_DELETED, f"volume {name!r} was deleted", msg_type, field="volume")
