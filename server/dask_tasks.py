"""What runs on a Dask worker: render a brick it holds, merge two subframes, finish.

Plain functions of this package (workers need it installed); the client side is
server/distributed.py.  Nothing here imports ``distributed`` at module level except through
:func:`_worker_address`, so the functions also run (and are tested) serially.

Per worker: ``_WINDOWS`` maps (volume token, brick index, generation) to the
:class:`renderer.window.WindowVolume` built around the scattered brick array (no copy), so
its caches - classified region, quantised normals, octree - serve every later frame with
the same transfer function; :func:`forget` drops a volume's windows when it is dropped or
re-placed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from renderer import bricks, composite
from renderer.params import kernel_mode
from renderer.view import make_geometry
from renderer.window import WindowVolume

#: On each worker: (token, index, generation) -> WindowVolume over the scattered brick.
_WINDOWS: dict[tuple[str, int, int], WindowVolume] = {}


@dataclass
class Merged:
    """A node of the compositing tree: the merged subframe of some bricks and, without
    their subframes, the bricks' records (renderer.bricks.Part with ``subframe=None``)."""

    subframe: object
    parts: list = field(default_factory=list)
    merge_ms: float = 0.0  # summed over the tree's nodes below and at this one


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def window(brick: np.ndarray, meta: dict) -> WindowVolume:
    """This worker's WindowVolume over ``brick`` (cached per token, index, generation)."""
    key = (meta["token"], int(meta["index"]), int(meta["generation"]))
    win = _WINDOWS.get(key)
    if win is None or win.data.a is not brick:
        for k in [k for k in _WINDOWS if k[:2] == key[:2] and k != key]:  # a widened brick's older box
            del _WINDOWS[k]
        win = _WINDOWS[key] = WindowVolume(brick, meta["start"], meta["shape"], meta["stats"], meta["spacing"],
                                           meta["name"], meta["modality"])
    return win


def render_brick(brick: np.ndarray, meta: dict, task: bricks.BrickTask) -> bricks.Part:
    """PPS + VWS of one brick from the brick this worker holds; the Part records where."""
    part = bricks.render_part(window(brick, meta), task)
    part.worker = _worker_address()
    return part


def _split(x):
    if isinstance(x, Merged):
        return x.subframe, x.parts, x.merge_ms
    return x.subframe, [replace(x, subframe=None)], 0.0


def merge_node(front, back, mode: int) -> Merged:
    """One node of the k-d tree (renderer.bricks.kd_reduce): ``front`` and ``back`` are
    Parts or Merged of two boxes of bricks; per ray in depth order (composite.merge_pair)."""
    t0 = time.perf_counter()
    sa, pa, ma = _split(front)
    sb, pb, mb = _split(back)
    sub = composite.merge_pair(sa, sb, mode)
    return Merged(sub, pa + pb, ma + mb + (time.perf_counter() - t0) * 1e3)


def finish_node(root, image_shape, mode: int, vmin: float, vmax: float):
    """(image float32 [H, W, C], Merged without its subframe): the tree's root finished."""
    t0 = time.perf_counter()
    sub, parts, ms = _split(root)
    image = composite.finish(sub, tuple(image_shape), mode, vmin, vmax)
    return image, Merged(None, parts, ms + (time.perf_counter() - t0) * 1e3), (sub.owned, sub.visited)


def warm_up(dtypes) -> float:
    """Load (or compile, once) every kernel path a brick of each dtype can take on this
    worker - the paths and variants of server.worker.warm_up, on brick windows (contiguous
    copies, what a scattered brick is), in the Dask worker's own process; run with ``client.run`` before a volume of a new dtype is served.  Returns ms."""
    import itertools

    from renderer.phantoms import sphere
    from renderer.pipeline import RenderParams
    from renderer.volume import Volume
    from renderer.window import resident_box

    from .worker import warmup_scenes

    t0 = time.perf_counter()
    for dt in dtypes:
        dt = np.dtype(dt)
        a = sphere(24)[0]
        vol = Volume((a * 200.0 if dt.kind in "iu" else a).astype(dt), name=f"warmup-{dt}")
        for scene, filt in itertools.product(warmup_scenes(), ("trilinear", "zoh")):
            rp = RenderParams(rx=20.0, ry=30.0, filter=filt, **scene)
            tasks = bricks.plan(vol, rp, 8, estimate_cost=False)[:1]  # a corner brick: windows cut on every axis
            for t in tasks:
                (x0, y0, z0), (x1, y1, z1) = resident_box(vol.shape, vol.spacing, t.lo, t.hi)
                box = np.array(vol.data[z0:z1, y0:y1, x0:x1], order="C", copy=True)
                part = bricks.render_part(WindowVolume(box, (x0, y0, z0), vol.shape, vol.stats, vol.spacing), t)
                merged = merge_node(part, part, kernel_mode(rp))
                shape = make_geometry(vol.shape, rp.view, vol.spacing, rp.sampling).image_shape
                finish_node(merged, shape, kernel_mode(rp), vol.stats["vmin"], vol.stats["vmax"])
    return (time.perf_counter() - t0) * 1e3


def forget(token: str) -> int:
    """Drop this worker's windows (and their caches) of volume ``token``; how many."""
    gone = [k for k in _WINDOWS if k[0] == token]
    for k in gone:
        del _WINDOWS[k]
    return len(gone)


def held(prefix: str = "permweb-brick-", dask_worker=None) -> dict:
    """This worker's own accounting of the bricks it holds (run with ``client.run``):
    ``{key: nbytes}`` of the data in its store whose key starts with ``prefix``, the same of
    every other key it holds (``others``), the worker's total managed bytes, its memory_limit and the bytes of its window caches."""
    out, others = {}, {}
    for k in list(dask_worker.data.keys()):
        if isinstance(k, str) and k.startswith(prefix):
            out[k] = int(getattr(dask_worker.data[k], "nbytes", 0))
        else:
            others[str(k)] = int(dask_worker.state.tasks[k].nbytes or 0) if k in dask_worker.state.tasks else -1
    return {"bricks": out, "others": others, "managed": int(dask_worker.state.nbytes),
            "memory_limit": dask_worker.memory_manager.memory_limit,
            "cache_bytes": int(sum(w.cache.nbytes for w in _WINDOWS.values()))}


def incoming_bytes(dask_worker=None) -> int:
    """Bytes this worker has fetched from other workers so far (its transfer log)."""
    log = getattr(dask_worker, "transfer_incoming_log", None)
    if log is None:
        log = getattr(dask_worker.state, "transfer_incoming_log", None) or []
    return int(sum(e.get("total", 0) for e in list(log)))


def _subframe_bytes(sub) -> int:
    return 0 if sub is None else int(sub.acc.nbytes + sub.zfirst.nbytes)


def nbytes(x) -> int:
    """Dask's size estimate of a Part / Merged: the bytes of its subframe's arrays (acc, zfirst).
    An estimate, used only for the workers' memory accounting and transfer logs: the few
    hundred bytes of pickled records are not counted (the bytes a frame really sends to the
    client are measured: server.distributed.serialized_bytes)."""
    return _subframe_bytes(x.subframe)


def _register_sizeof() -> None:
    """Teach Dask the size of a Part / Merged, so the workers' transfer logs and memory
    accounting count their subframes (dask's fallback, sys.getsizeof, sees ~100 bytes)."""
    try:
        from dask.sizeof import sizeof
    except ImportError:  # serial use without Dask
        return
    sizeof.register(bricks.Part)(nbytes)
    sizeof.register(Merged)(nbytes)


_register_sizeof()
