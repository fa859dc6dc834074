"""Multi-machine rendering with Dask distributed: each worker holds only its bricks.

Placement (once per volume, fixed): the MIMD decomposition of :mod:`renderer.bricks` cuts
the virtual grid into P bricks; the data box each brick can read at any view (its ghost
layer, :func:`renderer.window.resident_box`) is scattered to one worker - contiguous runs
of bricks per worker - and, with ``replicas=1``, a copy to the next worker.  The client
keeps the futures, so the bricks stay where they are.  Each worker wraps a brick in a
:class:`renderer.window.WindowVolume` (server/dask_tasks.py) whose caches hold the
classification, normals and octree of that brick only.

A frame: the client plans the bricks (no voxel data), submits one task per brick pinned to
a worker holding it (``workers=[addr], allow_other_workers=False``: the primary holder, or
with ``balance=True`` and replicas the less loaded of the two holders by the last frame's
brick times - the work follows the view, the data stays; measured no better than the
primary on 2 workers, docs/scaling.md, hence off by default), then either

* ``merge="cluster"``: the k-d tree parallel product (renderer.bricks.kd_reduce) as a tree
  of merge tasks on the workers plus a finish task; the client receives one image; or
* ``merge="client"``: the client gathers the P subframes and merges them here.

A frame whose reads reach outside a brick's box (a sampling finer than the placement's
ghost allows, or another brick grid) re-scatters the bricks concerned, wider.

Faults: a worker that leaves while a frame is in flight (watched every ``poll_s``) fails
the frame's attempt; the bricks it held are served from their replicas, re-scattered from
the client's copy onto the remaining workers, and the frame is retried once.  No worker,
or an unreachable scheduler: :class:`ClusterUnavailable` (the service answers 503).

    from dask.distributed import Client
    dr = DaskRenderer(Client("tcp://10.0.0.5:8786"))   # or a LocalCluster
    dr.add_volume(volume)
    image = dr.render("mri_head", RenderParams(rx=30)).image
"""

from __future__ import annotations

import collections
import itertools
import logging
import threading
import time
import uuid
from dataclasses import dataclass, field, replace

import numpy as np

from renderer import bricks
from renderer.params import DRAFT_SAMPLING, kernel_mode
from renderer.pipeline import RenderParams, RenderResult, Stage
from renderer.view import make_geometry
from renderer.volume import Volume
from renderer.window import resident_box

from . import dask_tasks
from .config import DASK_MERGE, DASK_MERGES

log = logging.getLogger("permweb.distributed")

MERGES = DASK_MERGES  # where a frame's subframes are merged (server/config.py holds both)

#: The placement's ghost covers every sampling >= this: the viewer's drafts' (renderer.params
#: DRAFT_SAMPLING), so drafts never widen a brick; a coarser frame widens what it needs once
#: (covering the registry's 0.25 would double the ghost again: 4 x 7 + 4 voxels per side).
MIN_SAMPLING = DRAFT_SAMPLING

#: Exceptions a brick task raises for a bad request (passed to the caller, never retried).
RENDER_ERRORS = (ValueError, TypeError, IndexError, KeyError)


def serialized_bytes(x) -> int:
    """Bytes of ``x`` as Dask serializes it for the wire (distributed.protocol: pickle
    protocol 5 header plus out-of-band buffers, before any comm compression) - what the
    client received for it, measured rather than estimated."""
    from distributed.protocol import serialize_bytelist

    return int(sum(memoryview(f).nbytes for f in serialize_bytelist(x)))


class ClusterUnavailable(RuntimeError):
    """The scheduler is unreachable or has no workers."""


class WorkerLost(RuntimeError):
    """A worker this frame used left before the frame was done."""


@dataclass
class Brick:
    index: int
    start: tuple[int, int, int]  # resident data box [start, stop), x y z
    stop: tuple[int, int, int]
    holders: list[str]  # worker addresses, primary first
    futures: list  # one Dask future per holder
    generation: int = 0

    @property
    def box_voxels(self) -> int:
        """Voxels of the resident box (x its itemsize: the bytes its holder keeps)."""
        return int(np.prod(np.subtract(self.stop, self.start)))


@dataclass
class Placement:
    volume: Volume
    token: str
    count: int
    grid: tuple[int, int, int]
    sampling: float
    bricks: list[Brick] = field(default_factory=list)
    last_ms: dict[int, float] = field(default_factory=dict)

    def meta(self, b: Brick) -> dict:
        v = self.volume
        return {"token": self.token, "index": b.index, "generation": b.generation, "start": b.start,
                "shape": v.shape, "stats": v.stats, "spacing": v.spacing, "name": v.name, "modality": v.modality}


@dataclass
class DaskRenderer:
    client: object  # dask.distributed.Client (synchronous)
    replicas: int = 0  # extra copies of each brick (0 or 1)
    bricks_per_worker: int = 1
    merge: str = DASK_MERGE
    balance: bool = False  # with replicas: per frame, each brick to the less loaded holder
    min_sampling: float = MIN_SAMPLING  # the placement's ghost covers samplings >= this without re-scattering
    poll_s: float = 0.25
    timeout_s: float = 60.0

    def __post_init__(self) -> None:
        if self.merge not in MERGES:
            raise ValueError(f"merge must be one of {MERGES}, got {self.merge!r}")
        self._placements: dict[str, Placement] = {}
        self._lock = threading.RLock()
        self._frames = itertools.count()
        self.stats = {"rescattered": 0, "retried": 0, "widened": 0}
        # Deferred releases: a frame running outside the lock still uses the brick futures it
        # was planned with, so futures (and placements) replaced meanwhile are released only
        # once every frame that started before the replacement has finished.
        self._epoch = 0  # bumped at each retirement
        self._active: collections.Counter = collections.Counter()  # start epoch -> frames in flight
        self._retired: list[tuple[int, object]] = []  # (epoch retired at, release callable)

    @classmethod
    def from_settings(cls, client, settings, **overrides) -> "DaskRenderer":
        """The renderer the service uses: its Dask fields from ``settings`` (server.config.Settings)."""
        return cls(client, replicas=settings.dask_replicas, merge=settings.dask_merge,
                   timeout_s=settings.render_timeout, **overrides)

    # ---- deferred release ---------------------------------------------------------------

    def _retire(self, release) -> None:
        """Call ``release`` (under the lock) once no frame that might use what it frees runs."""
        with self._lock:
            self._retired.append((self._epoch, release))
            self._epoch += 1
            self._sweep()

    def _sweep(self) -> None:
        oldest = min(self._active) if self._active else self._epoch
        keep = []
        for tag, release in self._retired:
            if tag < oldest:
                try:
                    release()
                except Exception as e:  # noqa: BLE001 - a dead cluster keeps nothing anyway
                    log.info("deferred release failed: %s", e)
            else:
                keep.append((tag, release))
        self._retired = keep

    def _begin(self) -> int:
        with self._lock:
            e = self._epoch
            self._active[e] += 1
            return e

    def _end(self, e: int) -> None:
        with self._lock:
            self._active[e] -= 1
            if not self._active[e]:
                del self._active[e]
            self._sweep()

    # ---- the cluster --------------------------------------------------------------------

    def workers(self) -> list[str]:
        """Addresses of the scheduler's live workers (asked now, sorted)."""
        if getattr(self.client, "status", "running") != "running":
            raise ClusterUnavailable(f"the Dask client is {self.client.status}: scheduler unreachable")
        try:
            ws = sorted(self.client.nthreads())
        except (OSError, TimeoutError) as e:
            raise ClusterUnavailable(f"the Dask scheduler is unreachable: {e}") from e
        if not ws:
            raise ClusterUnavailable("the Dask cluster has no workers")
        return ws

    def warm_up(self, dtypes, workers: list[str] | None = None) -> dict[str, float]:
        """server.dask_tasks.warm_up on ``workers`` (default every worker; ms each): the
        kernels for these dtypes loaded from numba's cache, or compiled once, before a frame
        waits for them."""
        return self.client.run(dask_tasks.warm_up, [np.dtype(d).str for d in dtypes], workers=workers)

    # ---- placement ----------------------------------------------------------------------

    def add_volume(self, volume: Volume, bricks_count: int | None = None, params: RenderParams | None = None) -> Placement:
        """Cut ``volume`` into bricks and scatter each (with its ghost) to its holders.  The
        scatter runs outside the lock (frames of other volumes go on); the old placement of
        the same name is released once the frames using it are done."""
        ws = self.workers()
        count = bricks_count or self.bricks_per_worker * len(ws)
        p = params or RenderParams()
        ref = bricks.plan(volume, p, count, estimate_cost=False)
        pl = Placement(volume, f"{volume.name}-{uuid.uuid4().hex[:10]}", count, ref[0].grid, p.sampling)
        copies = min(1 + self.replicas, len(ws))
        for t in ref:
            k = t.index * len(ws) // count
            start, stop = resident_box(volume.shape, volume.spacing, t.lo, t.hi, p.sampling,
                                       min(self.min_sampling, p.sampling))
            pl.bricks.append(Brick(t.index, start, stop, [ws[(k + c) % len(ws)] for c in range(copies)], []))
        self._scatter(pl, pl.bricks)
        with self._lock:
            old = self._placements.get(volume.name)
            self._placements[volume.name] = pl
        if old is not None:
            self._retire(lambda: self._release(old))
        return pl

    def _scatter(self, pl: Placement, todo: list[Brick], only: dict | None = None) -> None:
        """Send the boxes of ``todo`` to their holders (``only``: brick index -> the copy
        positions to send; the others keep their futures)."""
        by_worker: dict[str, dict] = {}
        v = pl.volume
        for b in todo:
            arr = None
            if len(b.futures) < len(b.holders):
                b.futures += [None] * (len(b.holders) - len(b.futures))
            for c, addr in enumerate(b.holders):
                if only is not None and c not in only.get(b.index, ()):
                    continue
                if arr is None:
                    (x0, y0, z0), (x1, y1, z1) = b.start, b.stop
                    # a writable copy: never the caller's pages (shared memory), and the kernels'
                    # numba specialisation for writable arrays (a read-only one is another type)
                    arr = np.array(v.data[z0:z1, y0:y1, x0:x1], order="C", copy=True)
                key = f"permweb-brick-{pl.token}-{b.index}-g{b.generation}-c{c}-{uuid.uuid4().hex[:6]}"
                by_worker.setdefault(addr, {})[key] = (b, c, arr)
        for addr, items in by_worker.items():
            futs = self.client.scatter({k: a for k, (_, _, a) in items.items()}, workers=[addr], direct=False)
            for k, (b, c, _) in items.items():
                b.futures[c] = futs[k]

    def _release(self, pl: Placement) -> None:
        for b in pl.bricks:
            for f in b.futures:
                if f is not None:
                    f.release()
        try:
            self.client.run(dask_tasks.forget, pl.token)
        except Exception as e:  # noqa: BLE001 - a dead cluster keeps nothing anyway
            log.info("could not drop the windows of %s: %s", pl.token, e)

    def drop_volume(self, name: str) -> None:
        with self._lock:
            pl = self._placements.pop(name, None)
        if pl is not None:
            self._retire(lambda: self._release(pl))

    def placement(self, name: str) -> Placement:
        if name not in self._placements:
            raise KeyError(f"volume {name!r} was not added to the Dask renderer")
        return self._placements[name]

    def _fit(self, name: str, params: RenderParams, count: int | None):
        """(placement, this frame's brick tasks, its bricks, its start epoch): re-place or
        widen bricks the frame would read outside of.  Widened bricks are new Brick objects
        in a new list (a frame in flight keeps the list it was planned with); their old
        futures are retired, released when the frames that may use them are done.  The
        caller ends the frame with :meth:`_end` (epoch)."""
        with self._lock:
            pl = self.placement(name)
            if count is not None and count != pl.count:
                pl = self.add_volume(pl.volume, count, params)
            tasks = bricks.plan(pl.volume, params, pl.count, estimate_cost=False)
            if tasks[0].grid != pl.grid:
                pl = self.add_volume(pl.volume, pl.count, params)
                tasks = bricks.plan(pl.volume, params, pl.count, estimate_cost=False)
            n = pl.volume.shape[::-1]
            wide, now = [], list(pl.bricks)
            for t, b in zip(tasks, pl.bricks):
                need0 = [max(0, a - 1) for a in t.region_start]
                need1 = [min(m, a + 1) for a, m in zip(t.region_stop, n)]
                if any(a < s for a, s in zip(need0, b.start)) or any(a > s for a, s in zip(need1, b.stop)):
                    s0, s1 = resident_box(pl.volume.shape, pl.volume.spacing, t.lo, t.hi, params.sampling, params.sampling)
                    nb = replace(b, start=tuple(min(a, c) for a, c in zip(b.start, s0)),
                                 stop=tuple(max(a, c) for a, c in zip(b.stop, s1)), holders=list(b.holders), futures=[],
                                 generation=b.generation + 1)
                    now[b.index] = nb
                    wide.append((b, nb))
            if wide:
                self._scatter(pl, [nb for _, nb in wide])
                pl.bricks = now
                old = [f for b, _ in wide for f in b.futures if f is not None]
                self._retire(lambda: [f.release() for f in old])
                self.stats["widened"] += len(wide)
            return pl, tasks, pl.bricks, self._begin()

    # ---- frames -------------------------------------------------------------------------

    def render(self, name: str, params: RenderParams, bricks_count: int | None = None, merge: str | None = None,
               measure: bool = False) -> RenderResult:
        """One frame over the cluster.  ``measure``: also ask the workers how many bytes
        they fetched from each other for it (two extra round trips; benchmarks, tests)."""
        merge = merge or self.merge
        if merge not in MERGES:
            raise ValueError(f"merge must be one of {MERGES}, got {merge!r}")
        t0 = time.perf_counter()
        for attempt in (1, 2):
            pl, tasks, bs, epoch = self._fit(name, params, bricks_count)
            try:
                res = self._frame(pl, tasks, bs, params, merge, measure)
            except RENDER_ERRORS:
                raise
            except ClusterUnavailable:
                raise
            except Exception as e:  # noqa: BLE001 - a worker died, data lost, comm closed
                if attempt == 2:
                    self.workers()  # ClusterUnavailable if that is what it is
                    raise WorkerLost(f"frame failed twice on the cluster: {type(e).__name__}: {e}") from e
                log.warning("frame of %s failed (%s: %s): recovering the bricks and retrying", name, type(e).__name__, e)
                self.stats["retried"] += 1
                self.recover(name)
                continue
            finally:
                self._end(epoch)
            res.info.update(attempts=attempt, wall_ms=(time.perf_counter() - t0) * 1e3)
            return res
        raise AssertionError("unreachable")

    def _choose(self, pl: Placement, bs: list[Brick], alive: set[str]) -> list[tuple[str, object]]:
        """(worker, brick future) per brick: a live holder; with replicas, longest brick
        first to the holder with the least work so far (the last frame's brick times)."""
        load: dict[str, float] = {}
        out: list[tuple[str, object] | None] = [None] * len(bs)
        order = sorted(bs, key=lambda b: -pl.last_ms.get(b.index, b.box_voxels * 1e-5))
        for b in order:
            cands = [(a, f) for a, f in zip(b.holders, b.futures) if a in alive and f is not None]
            if not cands:
                raise WorkerLost(f"no live holder of brick {b.index}")
            if not self.balance:
                cands = cands[:1]
            a, f = min(cands, key=lambda c: load.get(c[0], 0.0))
            load[a] = load.get(a, 0.0) + pl.last_ms.get(b.index, b.box_voxels * 1e-5)
            out[b.index] = (a, f)
        return out  # type: ignore[return-value]

    def _frame(self, pl: Placement, tasks, bs: list[Brick], params: RenderParams, merge: str,
               measure: bool) -> RenderResult:
        c = self.client
        frame = next(self._frames)
        ws = self.workers()
        chosen = self._choose(pl, bs, set(ws))
        before = c.run(dask_tasks.incoming_bytes) if measure else None
        t0 = time.perf_counter()
        futures: list = []  # every task of this frame: cancelled (released) when it ends, whatever happened
        try:
            leaves = [c.submit(dask_tasks.render_brick, f, pl.meta(b), t, workers=[a], allow_other_workers=False,
                               pure=False, key=f"permweb-render-{pl.token}-{frame}-{t.index}")
                      for t, b, (a, f) in zip(tasks, bs, chosen)]
            futures += leaves
            used = {a for a, _ in chosen}
            mode = kernel_mode(params)
            geom = make_geometry(pl.volume.shape, params.view, pl.volume.spacing, params.sampling)
            st = pl.volume.stats
            if merge == "cluster":
                nodes = itertools.count()

                def pair(a, b):
                    futures.append(c.submit(dask_tasks.merge_node, a, b, mode, pure=False,
                                            key=f"permweb-merge-{pl.token}-{frame}-{next(nodes)}"))
                    return futures[-1]

                root = bricks.kd_reduce(pl.grid, leaves.__getitem__, pair)
                fin = c.submit(dask_tasks.finish_node, root, geom.image_shape, mode, st["vmin"], st["vmax"], pure=False,
                               key=f"permweb-finish-{pl.token}-{frame}")
                futures.append(fin)
                self._wait([fin], used)
                got = fin.result()
                image, merged, (owned, visited) = got
                parts = merged.parts
                t1 = time.perf_counter()
                merge_ms = merged.merge_ms
            else:
                self._wait(leaves, used)
                got = full = c.gather(leaves)
                t1 = time.perf_counter()
                sub = bricks.merge(full, params, pl.grid)
                image = bricks.finish(pl.volume, params, sub)
                owned, visited = sub.owned, sub.visited
                parts = [replace(p, subframe=None) for p in full]
                merge_ms = (time.perf_counter() - t1) * 1e3
        finally:
            self._drop(futures)
        to_client = serialized_bytes(got)
        between = None
        if measure:
            after = c.run(dask_tasks.incoming_bytes)
            between = sum(after.get(a, 0) - before.get(a, 0) for a in after)
        parts = sorted(parts, key=lambda q: q.index)
        for q in parts:
            pl.last_ms[q.index] = q.ms
        per_worker: dict[str, float] = {}
        for q in parts:
            per_worker[q.worker] = per_worker.get(q.worker, 0.0) + q.ms
        busy = [v for v in per_worker.values() if v > 0]
        stages = bricks.combine_stages(parts) + [
            Stage("merge", "ran", merge_ms, f"k-d tree of {len(parts)} subframes, {merge} side")]
        info = {"bricks": len(parts), "workers": len(ws), "merge": merge, "frame_ms": (t1 - t0) * 1e3,
                "bytes_to_client": to_client, "bytes_between_workers": between, "per_worker_ms": per_worker,
                "spread": (max(busy) / min(busy)) if busy else 1.0, "parts_ms": [q.ms for q in parts],
                "brick_workers": [q.worker for q in parts]}
        return RenderResult(image, stages, geom, owned, visited, all(q.grey for q in parts), params.ert, info)

    def _drop(self, futures: list) -> None:
        """End a frame's tasks now, not when the garbage collector gets to their futures:
        the unfinished ones cancelled (a failed or timed-out frame stops using the cluster),
        every one released (the workers forget its result: they keep only their bricks)."""
        pending = [f for f in futures if not f.done()]
        if pending and getattr(self.client, "status", None) == "running":
            try:
                self.client.cancel(pending)
            except Exception as e:  # noqa: BLE001 - the cluster went: it keeps nothing
                log.info("could not cancel %d tasks: %s", len(pending), e)
        for f in futures:
            f.release()

    def _wait(self, futures: list, used: set[str]) -> None:
        """Until ``futures`` are done; WorkerLost as soon as a worker of ``used`` leaves."""
        deadline = time.monotonic() + self.timeout_s
        done = threading.Event()
        for f in futures:  # (distributed.wait would need a default client; this renderer has its own)
            f.add_done_callback(lambda _f: all(g.done() for g in futures) and done.set())
        while True:
            done.wait(self.poll_s)
            if all(f.done() for f in futures):
                for f in futures:
                    if f.status == "error":
                        f.result()  # raises the task's exception
                    elif f.status != "finished":
                        raise WorkerLost(f"result {f.key} is {f.status}")
                return
            gone = used - set(self.workers())
            if gone:
                raise WorkerLost(f"worker(s) {', '.join(sorted(gone))} left during the frame")
            if time.monotonic() > deadline:
                raise TimeoutError(f"the frame took longer than {self.timeout_s:g} s on the cluster")

    # ---- faults -------------------------------------------------------------------------

    def recover(self, name: str | None = None) -> int:
        """Bricks whose holders left: promote a live copy, re-scatter what is missing onto
        the live workers (fewest bricks first); how many copies were re-scattered.  New
        Brick objects in a new list: a frame in flight keeps the bricks it was planned with."""
        with self._lock:
            alive = self.workers()
            sent = 0
            for pl in [self._placements[name]] if name else list(self._placements.values()):
                count = {a: 0 for a in alive}
                for b in pl.bricks:
                    for a in b.holders:
                        if a in count:
                            count[a] += 1
                want = min(1 + self.replicas, len(alive))
                todo, only, now, lost = [], {}, [], []
                for b in pl.bricks:
                    keep = [(a, f) for a, f in zip(b.holders, b.futures) if a in count and f is not None]
                    lost += [f for a, f in zip(b.holders, b.futures) if a not in count and f is not None]
                    b = replace(b, holders=[a for a, _ in keep], futures=[f for _, f in keep])
                    now.append(b)
                    while len(b.holders) < want:
                        a = min((w for w in alive if w not in b.holders), key=lambda w: count[w])
                        count[a] += 1
                        b.holders.append(a)
                        only.setdefault(b.index, []).append(len(b.holders) - 1)
                    if b.index in only:
                        todo.append(b)
                if todo:
                    self._scatter(pl, todo, only)
                    sent += sum(len(v) for v in only.values())
                pl.bricks = now
                if lost:
                    self._retire(lambda lost=lost: [f.release() for f in lost])
            self.stats["rescattered"] += sent
            return sent

    def resident(self) -> dict[str, dict]:
        """Each worker's own accounting (server.dask_tasks.held) of the bricks it holds."""
        return self.client.run(dask_tasks.held)
