"""MIMD decomposition (seed section 3.3, Figs. 15-16): bricks -> subframes -> parallel product.

The virtual grid is cut into P bricks by a static object-space partition (P any positive
integer; bricks may be uneven).  Each brick is preprocessed on its own data region (PPS
with a ghost layer: the permutation can move a voxel up to ``PERM_DISPLACEMENT_BOUND``
voxels and trilinear reads one more, so the region is the brick grown by that much, and
the gradient gets one more voxel so it equals the whole volume's), warped to a subframe
over its own screen footprint, and the subframes are merged pairwise in a binary tree
(:func:`renderer.composite.merge`), per ray in depth order.

Executor-neutral API::

    tasks = plan(volume, params, P)           # small, picklable, no voxel data
    parts = [render_part(volume, t) for t in tasks]   # any executor, any process
    image = finish(volume, params, merge(parts, params))

A task names its volume (``task.volume``); the executor maps that name to the shared data
(for example a ``multiprocessing.shared_memory`` block mapped by every worker).

Equivalence: with early ray termination off (``ert = 1``; the default is 0.99) the merged image
equals the single-brick render within 1e-6 (float32 reassociation of the over operator)
for every P, angle, filter, classification order and mode; with ``ert < 1`` each brick
terminates its own rays, so the result differs by at most ``1 - ert``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from . import composite
from .params import RenderParams, kernel_mode
from .pipeline import prepare, render_plan, warp_stage
from .record import RenderResult, Stage
from .view import Geometry, make_geometry
from .volume import Volume
from .warp import Subframe


@dataclass(frozen=True)
class BrickTask:
    """One brick of one frame: what a worker needs besides the shared volume."""

    volume: str
    index: int
    lo: tuple[int, int, int]  # owned virtual box [lo, hi), x y z
    hi: tuple[int, int, int]
    region_start: tuple[int, int, int]  # data index box it reads (ghost included), x y z
    region_stop: tuple[int, int, int]
    params: RenderParams
    grid: tuple[int, int, int] = (1, 1, 1)  # bricks per axis (x, y, z); index = (k py + j) px + l
    cost: int = 0  # estimated work: voxels in non-empty octree leaves of the brick


@dataclass
class Part:
    """A rendered brick: its subframe and its stage record."""

    index: int
    subframe: Subframe
    stages: list[Stage]
    ms: float = 0.0
    grey: bool = True
    worker: str = ""  # who rendered it, where the executor records that (a Dask worker's address)


def brick_grid(P: int, nv) -> tuple[int, int, int]:
    """(px, py, pz) with px py pz = P that fits the grid and cuts the least face area."""
    if not isinstance(P, (int, np.integer)) or P < 1:
        raise ValueError(f"P (number of bricks) must be a positive integer, got {P!r}")
    nx, ny, nz = (int(n) for n in nv)
    best = None
    for px in range(1, P + 1):
        if P % px:
            continue
        for py in range(1, P // px + 1):
            if (P // px) % py:
                continue
            pz = P // px // py
            if px > nx or py > ny or pz > nz:
                continue
            cut = (px - 1) * ny * nz + (py - 1) * nx * nz + (pz - 1) * nx * ny
            if best is None or cut < best[0]:
                best = (cut, (px, py, pz))
    if best is None:
        raise ValueError(f"P = {P} bricks do not fit a {nx}x{ny}x{nz} grid (at most one brick per voxel)")
    return best[1]


def _cuts(n: int, k: int) -> list[int]:
    return [round(i * n / k) for i in range(k + 1)]


def data_region(geom: Geometry, lo, hi) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Data index box (start, stop), x y z, that every sample owned by [lo, hi) can read."""
    n = np.array(geom.data_shape_zyx[::-1])
    spx = np.array(geom.spacing_zyx[::-1], dtype=np.float64)
    scale = geom.h / spx
    c = (n - 1) / 2.0
    p_lo = (np.asarray(lo, float) - geom.cv) * scale + c
    p_hi = (np.asarray(hi, float) - 1 - geom.cv) * scale + c
    m = np.ceil(geom.margin * scale) + 2
    start = np.clip(np.floor(p_lo - m), 0, n).astype(int)
    stop = np.clip(np.ceil(p_hi + m) + 1, 0, n).astype(int)
    return tuple(int(v) for v in start), tuple(int(v) for v in stop)  # type: ignore[return-value]


def plan(volume: Volume, params: RenderParams, P: int, estimate_cost: bool = True) -> list[BrickTask]:
    """Static object-space partition of the frame into P bricks."""
    geom = make_geometry(volume.shape, params.view, volume.spacing, params.sampling)
    px, py, pz = brick_grid(P, geom.nv)
    xs, ys, zs = (_cuts(int(n), k) for n, k in zip(geom.nv, (px, py, pz)))
    leaf_cost = _leaf_costs(volume, params) if estimate_cost else None
    tasks = []
    for i, (k, j, l) in enumerate(itertools.product(range(pz), range(py), range(px))):
        lo = (xs[l], ys[j], zs[k])
        hi = (xs[l + 1], ys[j + 1], zs[k + 1])
        start, stop = data_region(geom, lo, hi)
        cost = int(np.prod(np.subtract(hi, lo)))
        if leaf_cost is not None:
            cost = _box_cost(leaf_cost, geom, lo, hi)
        tasks.append(BrickTask(volume.name, i, lo, hi, start, stop, params, (px, py, pz), cost))
    return tasks


def _leaf_costs(volume: Volume, params: RenderParams):
    """Per-voxel 0/1 "work" map from the whole volume's octree (composite mode), else None."""
    if params.mode != "composite" or params.octree == "off":
        return None
    whole = prepare(volume, params.with_(octree="on"))
    tree = whole.tree
    if tree is None:
        return None
    busy = tree.busy
    big = np.repeat(np.repeat(np.repeat(busy, tree.leaf_size, 0), tree.leaf_size, 1), tree.leaf_size, 2)
    nz, ny, nx = volume.shape
    return np.ascontiguousarray(big[:nz, :ny, :nx])


def _box_cost(busy: np.ndarray, geom: Geometry, lo, hi) -> int:
    """Busy data voxels inside the data box of the virtual box [lo, hi)."""
    n = np.array(geom.data_shape_zyx[::-1])
    spx = np.array(geom.spacing_zyx[::-1], dtype=np.float64)
    scale = geom.h / spx
    c = (n - 1) / 2.0
    a = np.clip(np.rint((np.asarray(lo, float) - 0.5 - geom.cv) * scale + c + 0.5), 0, n).astype(int)
    b = np.clip(np.rint((np.asarray(hi, float) - 0.5 - geom.cv) * scale + c + 0.5), 0, n).astype(int)
    return int(busy[a[2] : b[2], a[1] : b[1], a[0] : b[0]].sum())


def render_part(volume: Volume, task: BrickTask, backend: str = "numba") -> Part:
    """PPS + VWS + CS(partial) of one brick; ``volume`` is the (shared) whole volume."""
    t0 = time.perf_counter()
    p = task.params
    geom = make_geometry(volume.shape, p.view, volume.spacing, p.sampling)
    fplan = prepare(volume, p, backend, region=(task.region_start, task.region_stop), geom=geom)
    t1 = time.perf_counter()
    sub = render_plan(fplan, lo=task.lo, hi=task.hi, backend=backend)
    ms = (time.perf_counter() - t1) * 1e3
    stages = fplan.stages + [warp_stage(fplan, sub, ms, p.filter)]
    return Part(task.index, sub, stages, (time.perf_counter() - t0) * 1e3, fplan.grey)


def merge(parts: list[Part], params: RenderParams, grid: tuple[int, int, int] | None = None) -> Subframe:
    """Parallel product: binary-tree merge of the bricks' subframes.

    The tree is a k-d tree over the brick grid: every node is a box of bricks, split in
    half along its longest side, so the two subframes merged at a node belong to two boxes
    that each meet every ray in one contiguous run, and the per-ray depth test of
    :func:`renderer.composite.merge_pair` orders them exactly.  (Pairing bricks in plain
    index order would merge boxes that a ray can visit as a, c, b, where over does not
    commute.)
    """
    mode = kernel_mode(params)
    by_index = {q.index: q.subframe for q in parts}
    if grid is None:
        grid = _grid_of(len(parts), params, parts)
    return kd_reduce(grid, by_index.__getitem__, lambda a, b: composite.merge_pair(a, b, mode))


def kd_reduce(grid: tuple[int, int, int], leaf, pair):
    """The k-d tree of :func:`merge` over brick ``grid`` (px, py, pz) with ``leaf(index)``
    at the leaves and ``pair(front_box, back_box)`` at the nodes - executor-neutral, so a
    cluster can build the same tree of tasks (server/distributed.py)."""
    px, py, pz = grid

    def node(x0, x1, y0, y1, z0, z1):
        ext = (x1 - x0, y1 - y0, z1 - z0)
        if ext == (1, 1, 1):
            return leaf((z0 * py + y0) * px + x0)
        ax = int(np.argmax(ext))
        lo, hi = [(x0, x1), (y0, y1), (z0, z1)][ax]
        mid = (lo + hi) // 2
        a = [x0, x1, y0, y1, z0, z1]
        b = list(a)
        a[2 * ax + 1] = mid
        b[2 * ax] = mid
        return pair(node(*a), node(*b))

    return node(0, px, 0, py, 0, pz)


def _grid_of(n: int, params: RenderParams, parts) -> tuple[int, int, int]:
    if n == 1:
        return (1, 1, 1)
    raise ValueError("merge of several bricks needs the brick grid (plan(...)[0].grid)")


def finish(volume: Volume, params: RenderParams, merged: Subframe) -> np.ndarray:
    geom = make_geometry(volume.shape, params.view, volume.spacing, params.sampling)
    st = volume.stats
    return composite.finish(merged, geom.image_shape, kernel_mode(params), st["vmin"], st["vmax"])


def combine_stages(parts: list[Part]) -> list[Stage]:
    """One record for the frame: per stage the summed ms, 'ran' if any brick ran it."""
    out: list[Stage] = []
    for name in [s.name for s in parts[0].stages]:
        group = [s for q in parts for s in q.stages if s.name == name]
        statuses = {s.status for s in group}
        status = "ran" if "ran" in statuses else ("cached" if "cached" in statuses else "skipped")
        out.append(Stage(name, status, sum(s.ms for s in group), f"{len(parts)} bricks; " + group[0].why))
    return out


def assign(tasks: list[BrickTask], workers: int, balance: bool = True) -> list[list[BrickTask]]:
    """Static load balancing: bricks to workers by estimated cost (longest first, to the
    least loaded worker); ``balance=False`` deals contiguous runs of bricks instead."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    bins: list[list[BrickTask]] = [[] for _ in range(workers)]
    if not balance:
        for k, chunk in enumerate(np.array_split(np.arange(len(tasks)), workers)):
            bins[k] = [tasks[i] for i in chunk]
        return bins
    load = [0] * workers
    for t in sorted(tasks, key=lambda t: -t.cost):
        k = min(range(workers), key=lambda w: load[w])
        bins[k].append(t)
        load[k] += t.cost
    return bins


def spread(bins: list[list[BrickTask]]) -> float:
    """Busiest worker's work over the mean (1.0 = perfect balance)."""
    loads = [sum(t.cost for t in b) for b in bins]
    mean = sum(loads) / len(loads)
    return max(loads) / mean if mean else 1.0


@dataclass
class BrickedResult(RenderResult):
    parts_ms: list[float] = field(default_factory=list)


def render_bricked(volume: Volume, params: RenderParams, P: int, map_fn=map, backend: str = "numba") -> RenderResult:
    """Render via P bricks; ``map_fn(f, tasks)`` is the executor (builtin map = serial).

    ``f`` is :func:`render_part` bound to this process's volume, so this convenience is for
    executors that share the volume object (threads, fork); other executors call
    :func:`plan`, their own ``render_part`` over shared memory, then :func:`merge`.
    """
    t0 = time.perf_counter()
    tasks = plan(volume, params, P, estimate_cost=False)
    parts = list(map_fn(lambda t: render_part(volume, t, backend), tasks))
    t1 = time.perf_counter()
    merged = merge(parts, params, tasks[0].grid)
    image = finish(volume, params, merged)
    stages = combine_stages(parts) + [Stage("merge", "ran", (time.perf_counter() - t1) * 1e3, f"binary tree of {P} subframes")]
    geom = make_geometry(volume.shape, params.view, volume.spacing, params.sampling)
    res = BrickedResult(image, stages, geom, merged.owned, merged.visited, all(q.grey for q in parts), params.ert,
                        {"bricks": P, "wall_ms": (time.perf_counter() - t0) * 1e3})
    res.parts_ms = [q.ms for q in parts]
    return res


