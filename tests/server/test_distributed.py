"""Dask distributed backend on a real LocalCluster of worker processes (loopback): bricks
resident where they render, the image equal to the local render, each worker holding
only its bricks, faults, and a volume larger than any worker's memory limit."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from renderer.params import DRAFT_SAMPLING
from renderer.pipeline import RenderParams, render
from renderer.view import PERM_MARGIN
from renderer.volume import Volume

from tests.conftest import importable, require
from tests.server.dask_hold import hold_worker, wait_for_brick_task

#: Each worker's memory_limit here.  The process thresholds (pause / terminate / spill) are
#: off: they watch the whole process (~150 MB of Python + numba before any data) - what
#: this limit bounds is the data the worker holds, by the worker's own accounting.
MEMORY_LIMIT = 8 << 20

TOL = 1e-6  # renderer/bricks.py: bricks merged = the frame within 1e-6 (ert 1)

#: A worker's window caches per voxel of a brick's resident box, stated from what they hold
#: (renderer/normals.py, docs/performance.md): quantised normals 2 B/voxel when shaded
#: (pre-classified, the test's frames), the octree's leaf statistics well under 1 B/voxel; uint8 volumes classify through a 256-row
#: value table, no 16 B/voxel classified volume.  Plus a fixed allowance for the tables.
CACHE_B_PER_VOXEL = {"shaded": 4.0, "unshaded": 1.0}
CACHE_TABLES = 64 << 10


def _cluster_config():
    return {"distributed.worker.memory.target": False, "distributed.worker.memory.spill": False,
            "distributed.worker.memory.pause": False, "distributed.worker.memory.terminate": False}


@pytest.fixture(scope="module")
def client():
    require(importable("dask.distributed"), "Dask distributed", ".venv/bin/pip install -e '.[dist]'")
    import dask
    from dask import distributed

    with dask.config.set(_cluster_config()):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None, silence_logs=50, memory_limit=MEMORY_LIMIT)
        c = distributed.Client(cluster)
        from server import dask_tasks

        c.run(dask_tasks.warm_up, ["|u1"])  # kernels loaded (or compiled) before the first timed-out frame could wait
        yield c
        c.close()
        cluster.close()


def _vol(shape=(40, 40, 40), name="sl") -> Volume:
    """A uint8 head-like phantom of any shape: nested ellipsoids with a soft edge (cheap for big shapes)."""
    z, y, x = (np.linspace(-1, 1, n, dtype=np.float32) for n in shape)
    z, y, x = z[:, None, None], y[None, :, None], x[None, None, :]
    r = np.sqrt((x / 0.85) ** 2 + (y / 0.75) ** 2 + (z / 0.9) ** 2)
    a = np.clip((1.0 - r) * 8, 0, 1) * 120
    a += np.clip((1.0 - np.sqrt(((x - 0.25) / 0.3) ** 2 + (y / 0.35) ** 2 + ((z + 0.2) / 0.4) ** 2)) * 6, 0, 1) * 110
    return Volume(a.astype(np.uint8), name=name)


CASES = [
    (RenderParams(30, -20, 75, tf="mri_head", shading=True, ert=1.0), 2),
    (RenderParams(100, 45, -10, mode="mip", filter="zoh"), 4),
    (RenderParams(-60, 10, 200, classification="post", shading=True, ert=1.0, filter="zoh"), 3),
    (RenderParams(45, 45, 0, mode="minip", sampling=1.5), 6),
    (RenderParams(5, 170, 33, mode="average", sampling=DRAFT_SAMPLING), 6),  # a draft's sampling: the ghost covers it
    (RenderParams(5, 170, 33, mode="average", sampling=0.25), 6),  # coarser than the placement's ghost: widened
]


def test_cluster_render_equals_local_render(client):
    from server.distributed import DaskRenderer

    vol = _vol()
    dr = DaskRenderer(client, replicas=1, balance=True)  # bricks on either holder, by the last frame's times
    dr.add_volume(vol)
    workers = set(client.scheduler_info()["workers"])
    for p, n in CASES:
        if p.sampling == 0.25:
            assert dr.stats["widened"] == 0  # every frame so far, the draft sampling included, fitted the ghost
        ref = render(vol, p).image
        for merge in ("cluster", "client"):
            res = dr.render("sl", p, bricks_count=n, merge=merge, measure=True)
            assert res.info["bricks"] == n
            assert np.abs(res.image - ref).max() <= TOL, (p, n, merge)
            pl = dr.placement("sl")
            # every brick ran on a worker that holds it (pinned), and both workers worked
            ran = res.info["brick_workers"]
            assert all(w in b.holders for w, b in zip(ran, pl.bricks)), (ran, [b.holders for b in pl.bricks])
            assert set(ran) == workers
            # bytes to the client, measured (serialized results), against bounds from the image
            # alone: the cluster merge sends the float32 image plus a few records (< 2 KiB a
            # brick); the client merge n subframes, 20 B a pixel (acc RGBA float32 + zfirst
            # int32), each at most the image's size (its footprint) and all of them together
            # at least the pixels the volume covers (some of the image, here > 1/8 of it)
            got, px = res.info["bytes_to_client"], res.image.shape[0] * res.image.shape[1]
            if merge == "client":
                assert res.info["bytes_between_workers"] == 0
                assert px * 20 / 8 < got <= n * (px * 20 + 2048), (got, px)
            else:
                assert res.image.nbytes < got <= res.image.nbytes + n * 2048 + 4096, (got, res.image.nbytes)
    assert dr.stats["widened"] > 0  # the sampling-0.25 frame needed wider ghosts
    with pytest.raises(KeyError, match="was not added"):
        dr.render("nope", RenderParams())
    dr.drop_volume("sl")


def test_each_worker_holds_only_its_bricks(client):
    from server.distributed import DaskRenderer

    vol = _vol((32, 48, 128), "long")
    W = 2
    dr = DaskRenderer(client, replicas=0)
    pl = dr.add_volume(vol)
    p = RenderParams(20, 30, 10, ert=1.0)
    res = dr.render("long", p)
    assert np.abs(res.image - render(vol, p).image).max() <= TOL
    assert res.info["brick_workers"] == [b.holders[0] for b in pl.bricks]  # each brick where it lives
    # the worker keeps its brick's derived data (normals, octree): the same scene again reuses them
    shaded = p.with_(shading=True)
    assert {s.name: s.status for s in dr.render("long", shaded).stages}["gradient"] == "ran"
    stages = {s.name: s.status for s in dr.render("long", shaded).stages}
    assert stages["gradient"] == "cached" and stages["octree"] == "cached", stages
    held = dr.resident()
    assert len(held) == W
    nz, ny, nx = vol.shape
    # Ghost width per side, in data voxels (uniform spacing, stated from the method, not the
    # code): the permutation's worst displacement, PERM_MARGIN virtual voxels of the coarsest
    # grid the placement covers (1 / DRAFT_SAMPLING data voxels each); + 2 for the trilinear
    # footprint (the far corner of the sample's cell, and the sample's position rounded down);
    # + 1 for the gradient stencil (central differences); + 1 for the cut rounded to a virtual
    # voxel.  The cut plane is x: one slab of that width on the inner side of each brick.
    width = PERM_MARGIN / DRAFT_SAMPLING + 2 + 1 + 1
    ghost = width * ny * nz
    for addr, h in held.items():
        mine = [b for b in pl.bricks if b.holders == [addr]]
        assert len(mine) == 1, (addr, [b.holders for b in pl.bricks])
        # the worker's own store: exactly its brick's box, which is half the volume plus a ghost slab
        assert sum(h["bricks"].values()) == sum(b.box_voxels for b in mine) * vol.data.itemsize
        assert vol.data.nbytes / W < sum(h["bricks"].values()) <= vol.data.nbytes / W + ghost
        # and beside Dask's store, its window caches (normals, octree) of that brick only
        bound = CACHE_B_PER_VOXEL["shaded"] * sum(b.box_voxels for b in mine) + CACHE_TABLES
        assert 0 < h["cache_bytes"] <= bound, (addr, h["cache_bytes"], bound)
    dr.drop_volume("long")


def test_volume_larger_than_any_worker_memory_limit(client):
    from server.distributed import DaskRenderer

    n = int(np.ceil((1.5 * MEMORY_LIMIT) ** (1 / 3))) + 1
    vol = _vol((n, n, n), "big")
    limits = {a: h["memory_limit"] for a, h in client.run(lambda dask_worker: {"memory_limit":
                                                                               dask_worker.memory_manager.memory_limit}).items()}
    assert vol.data.nbytes >= 1.5 * max(limits.values())  # broadcasting a copy to each worker could not fit
    dr = DaskRenderer(client, replicas=0)
    dr.add_volume(vol)
    p = RenderParams(15, -25, 5, tf="mri_head", ert=1.0)
    assert np.abs(dr.render("big", p).image - render(vol, p).image).max() <= TOL
    # what each worker keeps once the frame's results are released (DaskRenderer releases
    # them when the frame ends; the scheduler tells the workers asynchronously): exactly the
    # keys of its bricks, nothing else - waited for, and a failure if not so within 30 s
    want = {}
    for b in dr.placement("big").bricks:
        want.setdefault(b.holders[0], set()).update(f.key for f in b.futures)
    deadline = time.monotonic() + 30
    while True:
        held = dr.resident()
        if all(set(h["bricks"]) == want.get(a, set()) and not h["others"] for a, h in held.items()):
            break
        if time.monotonic() > deadline:
            pytest.fail(f"30 s after the frame the workers still hold more than their bricks: "
                        f"{ {a: (h['others'], sorted(set(h['bricks']) - want.get(a, set()))) for a, h in held.items()} }")
        time.sleep(0.05)
    for addr, h in held.items():
        bricks = sum(h["bricks"].values())
        assert bricks == h["managed"] <= h["memory_limit"], (addr, h)
        box = sum(b.box_voxels for b in dr.placement("big").bricks if b.holders == [addr])
        assert h["cache_bytes"] <= CACHE_B_PER_VOXEL["unshaded"] * box + CACHE_TABLES, (addr, h["cache_bytes"], box)
    dr.drop_volume("big")


def _kill_a_worker_mid_frame(client, dr, name, p):
    """Render in a thread; SIGKILL one worker's process while the frame's brick task waits on
    it.  Deterministic: the victim's one thread is first taken by a task that waits on a
    distributed.Event, so the frame's brick task pinned there is queued behind it and the
    frame cannot finish before the kill; the kill happens once the scheduler shows that
    brick task processing on the victim.  Returns (result, victim address)."""
    from server import dask_tasks

    pids = client.run(os.getpid)
    victim = sorted(pids)[0]
    blocker, gate = hold_worker(client, victim)
    out = {}
    th = threading.Thread(target=lambda: out.update(res=dr.render(name, p)), daemon=True)
    th.start()
    wait_for_brick_task(client, victim, "the frame's brick task")
    assert th.is_alive()  # its brick on the victim is queued behind the blocker
    os.kill(pids[victim], signal.SIGKILL)
    th.join(60)
    assert not th.is_alive()
    gate.set()
    client.cancel([blocker])
    # the nanny restarts the worker (another address); wait for two again, and warm the new
    # one up as the service does, so later frames do not compile inside their timeouts
    client.wait_for_workers(2, timeout=30)
    new = [a for a in client.scheduler_info()["workers"] if a not in pids]
    client.run(dask_tasks.warm_up, ["|u1"], workers=new)
    return out.get("res"), victim


@pytest.mark.parametrize("replicas", [1, 0], ids=["from-replica", "re-scatter"])
def test_worker_lost_mid_frame(client, replicas):
    from server.distributed import DaskRenderer

    vol = _vol((64, 64, 64), f"f{replicas}")
    dr = DaskRenderer(client, replicas=replicas)
    dr.add_volume(vol)
    slow = RenderParams(20, 30, 40, tf="mri_head", shading=True, ert=1.0)  # held back by the blocker, not slow
    res, victim = _kill_a_worker_mid_frame(client, dr, vol.name, slow)
    assert res is not None and np.abs(res.image - render(vol, slow).image).max() <= TOL
    assert dr.stats["retried"] == 1
    assert all(victim not in b.holders for b in dr.placement(vol.name).bricks)
    if replicas == 0:
        assert dr.stats["rescattered"] >= 1
    nxt = RenderParams(-10, 5, 60, ert=1.0)
    assert np.abs(dr.render(vol.name, nxt).image - render(vol, nxt).image).max() <= TOL
    dr.drop_volume(vol.name)


def test_a_frame_widening_bricks_leaves_a_frame_in_flight_its_bricks(client):
    """Frame A waits on a worker (its thread held by an Event-waiting task) while frame B,
    coarser than the placement's ghost, widens every brick: B's new bricks are scattered, A's
    old ones are retired but kept until A is done; both images equal the local render."""
    from server.distributed import DaskRenderer

    vol = _vol((40, 40, 40), "cc")
    dr = DaskRenderer(client)
    pl = dr.add_volume(vol)
    old = [f.key for b in pl.bricks for f in b.futures]
    victim = sorted(client.scheduler_info()["workers"])[0]
    blocker, gate = hold_worker(client, victim)
    pa, pb = RenderParams(30, 20, 10, ert=1.0), RenderParams(-40, 15, 70, ert=1.0, sampling=0.25)
    out = {}
    ta = threading.Thread(target=lambda: out.update(a=dr.render("cc", pa)), daemon=True)
    ta.start()
    wait_for_brick_task(client, victim, "frame A's brick task")
    tb = threading.Thread(target=lambda: out.update(b=dr.render("cc", pb)), daemon=True)
    tb.start()
    deadline = time.monotonic() + 30
    while not dr.stats["widened"]:
        assert time.monotonic() < deadline, "frame B did not widen the bricks"
        time.sleep(0.01)
    assert ta.is_alive() and dr._retired  # A still runs: the bricks it uses are retired, not released
    gate.set()
    ta.join(60)
    tb.join(60)
    client.cancel([blocker])
    assert np.abs(out["a"].image - render(vol, pa).image).max() <= TOL
    assert np.abs(out["b"].image - render(vol, pb).image).max() <= TOL
    assert not dr._retired  # both done: the old bricks released
    assert not set(old) & {f.key for b in dr.placement("cc").bricks for f in b.futures}
    dr.drop_volume("cc")
