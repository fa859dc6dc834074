"""A render worker: a process forked by the render server that renders one job at a time.

Life of a worker:
  1. ``run()`` is entered in the freshly forked child (see ``server.supervisor``).  The
     child has inherited the parent's shared-memory mappings of every volume; it wraps each
     in a read-only ndarray view and its own :class:`renderer.volume.Volume` (so derived
     arrays - gradient, classified volume - are cached per worker, in private memory).
  2. It sets its numba thread count and **warms up**: it renders tiny synthetic volumes of
     each loaded dtype through every kernel path (pre/post classification, shading, MIP,
     MinIP, average), which loads the numba kernels from their on-disk cache (``cache=True``)
     or compiles them once (seconds).  Read-only arrays are a distinct numba type, so the
     warm-up arrays are read-only like the shared volumes.
  3. It sends READY {pid, warmup_ms, threads, job_types} and then serves JOB messages from
     its channel until EOF (the parent went away or is shutting down): then it exits.
  4. Between jobs the channel may bring ADD_VOLUME {descriptor} - a volume uploaded after
     this worker was forked: it maps the block read-only by name (``SharedVolume.attach``,
     no resource tracker), warms the kernels up for its dtype if no loaded volume had it,
     and answers VOLUME_ADDED - or DROP_VOLUME {name}: it forgets the volume and its derived
     arrays, unmaps the block (the parent unlinks it) and answers VOLUME_DROPPED.  The
     parent dispatches no job to a worker with such an answer outstanding, and the channel
     is ordered, so a job never finds its volume missing.

Job types (``JOBS``): the header's ``job`` names the handler.
  frame   render one whole frame and encode it (PNG/GIF/NPY) *in the worker*, so encoding
          is parallel across workers and only the small encoded image crosses the socket.
  brick   one brick of a frame decomposed by renderer.bricks (plan / render_part); the
          payload is the brick's Subframe (acc float32 + zfirst int32); the render server
          merges the subframes (renderer.bricks.merge) and encodes the image.
  calibrate  renderer.quality.calibrate of the volume for the job's scene (``calibrate``:
          {angles, frames}); the reply header carries the table (server.scene), no payload.
          The render server keeps the table and chooses (server/calibrations.py); a frame
          job always arrives with a plain setting.

Numba threads: each job header may carry ``threads``; the server sets it to
``max(1, cores // busy workers)`` at dispatch, so a lone request uses every core through
the kernels' threads (numba's ``prange`` loops; the warp's row parts, renderer.threads)
while W concurrent frames do not oversubscribe the cores (both split the work statically,
which makes oversubscription costly: a frame waits for its slowest part).  A fixed count
can be forced with ``PERMWEB_NUMBA_THREADS``.
"""

from __future__ import annotations

import itertools
import os
import socket
import sys
import time
import traceback
from typing import Callable

import numpy as np

from .protocol import ErrorCode, MsgType, error_header, recv_message, send_message
from .replies import encode_brick, frame_header

#: job name -> handler(volumes, job header) -> (reply header, payload bytes)
JOBS: dict[str, Callable[[dict, dict], tuple[dict, bytes]]] = {}


def register_job(name: str):
    def deco(fn):
        JOBS[name] = fn
        return fn
    return deco


class JobError(Exception):
    """A job the worker refuses (bad parameters, unknown volume): reported, not a crash."""

    def __init__(self, code: ErrorCode, message: str, **extra):
        super().__init__(message)
        self.code, self.extra = ErrorCode(code), extra


def _set_threads(n: int | None) -> int:
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    n = top if not n else max(1, min(int(n), top))
    if numba.get_num_threads() != n:
        numba.set_num_threads(n)
    return n


def _volume_and_params(volumes: dict, job: dict):
    """The job's loaded volume and its JSON params as RenderParams; a custom transfer
    function or a window is built here, against this volume's value range (server.scene)."""
    from .scene import params_from_json

    name = job.get("volume")
    if name not in volumes:
        raise JobError(ErrorCode.UNKNOWN_VOLUME, f"volume {name!r} is not loaded", allowed=sorted(volumes))
    try:
        return volumes[name], params_from_json(job.get("params", {}), volumes[name].stats)
    except (TypeError, ValueError) as e:
        raise JobError(ErrorCode.BAD_PARAMS, str(e)) from None


@register_job("frame")
def frame_job(volumes: dict, job: dict) -> tuple[dict, bytes]:
    from renderer.image import encode
    from renderer.pipeline import render

    volume, params = _volume_and_params(volumes, job)
    threads = _set_threads(job.get("threads"))
    t0 = time.perf_counter()
    res = render(volume, params)
    t1 = time.perf_counter()
    try:
        data = encode(res.image, job.get("format", "png"), job.get("size"), grey=res.grey)
    except ValueError as e:
        raise JobError(ErrorCode.BAD_PARAMS, str(e)) from None
    t2 = time.perf_counter()
    header = frame_header("frame", id=job.get("id"), threads=threads, render_ms=res.total_ms, frame_ms=(t1 - t0) * 1e3,
                          encode_ms=(t2 - t1) * 1e3, stages=res.stages, image_shape=res.image.shape, grey=res.grey,
                          fmt=job.get("format", "png"), nbytes=len(data))
    return header, data


def _calibrate(volume, params, job: dict, threads: int, render_fn=None) -> dict:
    """renderer.quality.calibrate for the job's scene, as the JSON table (server.scene);
    ``render_fn``: how each frame is rendered (default here; the Dask backend: the cluster)."""
    from renderer.quality import calibrate

    from .scene import calibration_to_json

    spec = job["calibrate"]
    try:
        angles = tuple(tuple(float(x) for x in a) for a in spec["angles"])
        frames = int(spec["frames"])
    except (KeyError, TypeError, ValueError) as e:
        raise JobError(ErrorCode.BAD_PARAMS, f"bad calibration spec: {e}") from None
    t0 = time.perf_counter()
    cal = calibrate(volume, params, angles=angles, frames=frames, render_fn=render_fn)
    ms = (time.perf_counter() - t0) * 1e3
    return calibration_to_json(cal, job.get("volume"), job.get("params", {}), frames, ms, pid=os.getpid(), threads=threads)


@register_job("calibrate")
def calibrate_job(volumes: dict, job: dict) -> tuple[dict, bytes]:
    volume, params = _volume_and_params(volumes, job)
    threads = _set_threads(job.get("threads"))
    table = _calibrate(volume, params, job, threads)
    return {"id": job.get("id"), "job": "calibrate", "pid": os.getpid(), "threads": threads, "calibration": table}, b""


_PLANS: dict = {}


@register_job("brick")
def brick_job(volumes: dict, job: dict) -> tuple[dict, bytes]:
    """One brick of a frame cut into ``parts`` bricks (renderer.bricks).

    Every worker computes the same static plan from (volume, params, parts) - it is cheap
    and deterministic - and renders brick ``part`` over the shared volume; the reply's
    payload is the brick's subframe (server.replies.encode_brick); the render server merges
    them (binary tree) and encodes.
    """
    from renderer import bricks

    volume, params = _volume_and_params(volumes, job)
    try:
        n, i = int(job["parts"]), int(job["part"])
    except (TypeError, ValueError, KeyError) as e:
        raise JobError(ErrorCode.BAD_PARAMS, str(e)) from None
    threads = _set_threads(job.get("threads"))
    key = (job.get("volume"), repr(sorted(job.get("params", {}).items())), n)
    tasks = _PLANS.get(key)
    if tasks is None:
        tasks = bricks.plan(volume, params, n, estimate_cost=False)
        if len(_PLANS) > 64:
            _PLANS.clear()
        _PLANS[key] = tasks
    part = bricks.render_part(volume, tasks[i])
    return encode_brick(part, tasks[i].grid, id=job.get("id"), job="brick", threads=threads)


# ---- warm-up ----------------------------------------------------------------------------

#: (mode, classification, shading) combinations that reach every compiled kernel path.
WARMUP_PATHS = (
    ("composite", "pre", False),
    ("composite", "pre", True),
    ("composite", "post", False),
    ("composite", "post", True),
    ("mip", "pre", False),
    ("minip", "pre", False),
    ("average", "pre", False),
)


def _warm_volume(dtype: np.dtype):
    from renderer.phantoms import sphere
    from renderer.volume import Volume

    a = sphere(24)[0]  # 24^3: with 8^3 octree leaves the corner leaves are empty
    a = (a * 200.0 if dtype.kind in "iu" else a).astype(dtype)
    a.flags.writeable = False
    return Volume(a, name=f"warmup-{dtype}")


def _variants() -> list[dict]:
    """The parameter sets, beyond the defaults, that reach another compiled specialisation
    of a kernel (numba compiles per argument type, not per value): exact normals put a
    float32 gradient (post) or a shaded classified volume (pre) into the warp; the Sobel
    gradient is encoded from a float32 gradient array (``normals.encode``) where the default
    central differences are encoded straight from the data (``normals.gradient_encode``).
    tests/server/test_warmup.py holds every choice of the form to this list."""
    return [{}, {"normals": "exact"}, {"gradient": "sobel"}]


def warmup_scenes() -> list[dict]:
    """RenderParams keywords of every kernel path the warm-up renders (each in both
    filters): :data:`WARMUP_PATHS`, the shaded composite ones with each of :func:`_variants`
    (normals and gradients are computed for shading only)."""
    return [dict(mode=mode, classification=cls, shading=shading, **extra)
            for mode, cls, shading in WARMUP_PATHS
            for extra in (_variants() if mode == "composite" and shading else [{}])]


def warm_up(volumes: dict, bricks: bool = False) -> float:
    """Run every kernel path once per loaded dtype (and, for brick jobs, on brick regions,
    which are non-contiguous views: another numba type); returns the milliseconds."""
    from renderer.image import encode
    from renderer.pipeline import RenderParams, render

    t0 = time.perf_counter()
    for dt in sorted({v.data.dtype.str for v in volumes.values()}):
        vol = _warm_volume(np.dtype(dt))
        for scene, filt in itertools.product(warmup_scenes(), ("trilinear", "zoh")):
            rp = RenderParams(rx=20.0, ry=30.0, filter=filt, **scene)
            res = render(vol, rp)
            if bricks:
                from renderer.bricks import plan, render_part

                # a corner brick of a 2x2x2 grid: its region is cut along x, so the data
                # view is non-contiguous ('A' layout), as most bricks of a real volume are
                render_part(vol, plan(vol, rp, 8, estimate_cost=False)[0])
        encode(res.image, "png", 16, res.grey)
        encode(res.image, "gif", 16, res.grey)
    return (time.perf_counter() - t0) * 1e3


# ---- the process ------------------------------------------------------------------------


def run(chan: socket.socket, shared: dict, threads: int | None = None, warmup: bool = True, bricks: bool = False) -> None:
    """The worker's main loop; never returns (exits the process)."""
    code = 0
    try:
        code = _serve(chan, shared, threads, warmup, bricks)
    except BaseException:  # noqa: BLE001 - a worker must never fall back into the parent's code
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


# ---- volumes added / dropped at run time -------------------------------------------------


def add_volume(shared: dict, volumes: dict, desc: dict, warmed: set | None, bricks: bool = False) -> dict:
    """Map an uploaded volume's block (read-only, by name); the VOLUME_ADDED header."""
    from .shm import SharedVolume

    name = desc.get("name")
    t0 = time.perf_counter()
    try:
        old = shared.get(name)
        if old is not None and old.shm.name == desc.get("shm"):
            return {"name": name, "already": True}
        if old is not None:
            drop_volume(shared, volumes, name)
        try:
            sv = SharedVolume.attach(desc)
        except FileNotFoundError:
            # the volume was deleted (its block unlinked) before this message reached us:
            # nothing to map, and nothing wrong with this worker (the DROP_VOLUME follows)
            return {"name": name, "shm": desc.get("shm"), "missing": True}
        shared[name] = sv
        volumes[name] = sv.volume()
        warm = 0.0
        if warmed is not None and sv.dtype not in warmed:
            warm = warm_up({name: volumes[name]}, bricks)  # a dtype no loaded volume had: compile / load it now
            warmed.add(sv.dtype)
        return {"name": name, "shm": desc.get("shm"), "ms": round((time.perf_counter() - t0) * 1e3, 3),
                "warmup_ms": round(warm, 1)}
    except Exception as e:  # noqa: BLE001 - reported; the parent replaces this worker
        volumes.pop(name, None)
        shared.pop(name, None)
        return {"name": name, "error": f"{type(e).__name__}: {e}"}


def drop_volume(shared: dict, volumes: dict, name) -> dict:
    """Forget a volume (and its derived arrays) and unmap its block; the VOLUME_DROPPED header."""
    import gc

    volumes.pop(name, None)
    sv = shared.pop(name, None)
    for k in [k for k in _PLANS if k[0] == name]:
        del _PLANS[k]
    unmapped = False
    if sv is not None:
        gc.collect()  # views of the block held by derived-array caches
        try:
            if sv.owner:
                sv.shm.close()  # inherited from the parent at fork: unmap only, the parent unlinks
            else:
                sv.close()
            unmapped = True
        except BufferError:
            pass  # a view is still alive: the pages go when this worker exits
    return {"name": name, "known": sv is not None, "unmapped": unmapped}


def _serve(chan: socket.socket, shared: dict, threads: int | None, warmup: bool, bricks: bool = False) -> int:
    chan.setblocking(True)
    shared = dict(shared)  # this worker's own map: name -> SharedVolume (inherited or attached)
    volumes = {name: sv.volume() for name, sv in shared.items()}
    n = _set_threads(threads)
    warm_ms = warm_up(volumes, bricks) if warmup else 0.0
    warmed = {v.data.dtype.str for v in volumes.values()} if warmup else None
    send_message(chan, MsgType.READY, {"pid": os.getpid(), "warmup_ms": round(warm_ms, 1), "threads": n,
                                       "job_types": sorted(JOBS)})
    while True:
        msg = recv_message(chan)
        if msg is None:
            return 0
        if msg.type == MsgType.ADD_VOLUME:
            send_message(chan, MsgType.VOLUME_ADDED, add_volume(shared, volumes, msg.header, warmed, bricks))
            continue
        if msg.type == MsgType.DROP_VOLUME:
            send_message(chan, MsgType.VOLUME_DROPPED, drop_volume(shared, volumes, msg.header.get("name")))
            continue
        if msg.type != MsgType.JOB:
            send_message(chan, MsgType.FAIL, error_header(ErrorCode.PROTOCOL, f"worker expects JOB, got {msg.type.name}"))
            continue
        job = msg.header
        handler = JOBS.get(job.get("job"))
        try:
            if handler is None:
                raise JobError(ErrorCode.BAD_JOB, f"job type {job.get('job')!r} unknown; this worker runs {', '.join(sorted(JOBS))}")
            header, payload = handler(volumes, job)
        except JobError as e:
            send_message(chan, MsgType.FAIL, {"id": job.get("id"), **error_header(e.code, str(e), **e.extra)})
        except Exception as e:  # noqa: BLE001 - a failed render must not take the worker down
            traceback.print_exc()
            send_message(chan, MsgType.FAIL, {"id": job.get("id"),
                                              **error_header(ErrorCode.RENDER_ERROR, f"{type(e).__name__}: {e}")})
        else:
            send_message(chan, MsgType.DONE, header, payload)
