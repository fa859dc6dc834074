"""MIMD decomposition (renderer/bricks.py): any number of bricks gives the same image (with
early ray termination off, ert=1: with it each brick stops its own rays)."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import pickle
from multiprocessing import shared_memory

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from renderer import bricks
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan
from renderer.pipeline import render
from renderer.view import View, make_geometry, permute
from renderer.volume import Volume
from server.volumes import builtin_head
from tests.renderer.test_view import grid_points

TOL = 1e-6  # float32 reassociation of the over operator between subframes
P_VALUES = (1, 2, 3, 4, 7, 8, 16, 27, 64)


@pytest.fixture(scope="module")
def vol():
    rng = np.random.default_rng(7)
    data = shepp_logan(20) + rng.uniform(0, 0.05, (20, 20, 20)).astype(np.float32)  # dense to the border
    return Volume(data, name="sl20")


SCENES = st.sampled_from(
    [dict(mode="composite", classification=c, shading=s) for c in ("pre", "post") for s in (False, True)]
    + [dict(mode=m) for m in ("mip", "minip", "average")]
)
ANGLE = st.floats(-400, 400, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(P=st.sampled_from(P_VALUES), rx=ANGLE, ry=ANGLE, rz=ANGLE, filt=st.sampled_from(["zoh", "trilinear"]), scene=SCENES)
def test_any_brick_count_gives_the_single_brick_image(vol, P, rx, ry, rz, filt, scene):
    p = RenderParams(rx, ry, rz, filter=filt, tf="mri_head", **scene, ert=1.0)
    single = render(vol, p)
    many = bricks.render_bricked(vol, p, P)
    assert np.abs(many.image - single.image).max() <= TOL


@pytest.mark.parametrize("P", P_VALUES)
def test_every_brick_count_on_a_fixed_oblique_view(vol, P):
    p = RenderParams(33, -71, 128, tf="mri_head", shading=True, classification="post", ert=1.0)
    assert np.abs(bricks.render_bricked(vol, p, P).image - render(vol, p).image).max() <= TOL


def test_trilinear_reads_the_neighbours_ghost_not_zero(vol):
    """A brick's samples near its faces interpolate with the next brick's voxels."""
    p = RenderParams(0, 0, 0, filter="trilinear", mode="average", octree="off")
    task = bricks.plan(vol, p, 2)[0]
    assert task.region_stop[0] > task.hi[0] or task.region_stop[1] > task.hi[1] or task.region_stop[2] > task.hi[2]
    # At an oblique view the single render equals the merge only if the ghost is right:
    q = RenderParams(10, 47, 3, filter="trilinear", mode="average")
    assert np.abs(bricks.render_bricked(vol, q, 2).image - render(vol, q).image).max() <= TOL


@pytest.mark.parametrize("angles", [(30, 40, 50), (100, -45, 170), (89.999999, 0, 0), (13, 77, -121)])
@pytest.mark.parametrize("edge", [4, 5, 8])
def test_rays_meet_each_brick_in_one_contiguous_run(angles, edge):
    """The design-notes fact the depth-ordered merge relies on (uneven bricks included)."""
    shape = (19, 22, 17)
    g = make_geometry(shape, View(*angles))
    q = grid_points(shape)
    s = permute(g, q)
    brick = (q[:, 0] // edge) * 10000 + (q[:, 1] // edge) * 100 + q[:, 2] // edge
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    s, brick = s[order], brick[order]
    ray = s[:, 0] * 100000 + s[:, 1]
    seen: dict = {}
    for i in range(len(s)):
        key = (ray[i], brick[i])
        if key in seen and seen[key] != i - 1:
            pytest.fail(f"ray {s[i, :2]} re-enters brick {brick[i]}")
        seen[key] = i


def test_tasks_and_subframes_are_small_and_picklable(vol):
    p = RenderParams(20, 30, 40, tf="mri_head", ert=1.0)
    tasks = bricks.plan(vol, p, 8)
    for t in tasks:
        blob = pickle.dumps(t)
        assert len(blob) < 2000 and b"sl20" in blob  # names the volume, carries no voxels
    part = bricks.render_part(vol, tasks[0])
    full = render(vol, p).image
    assert part.subframe.acc.size < full.size  # a subframe covers only the brick's footprint
    pickle.loads(pickle.dumps(part))


# ---- a real process pool over shared memory ------------------------------------------

_SHARED: dict = {}


def _attach(name, shape, dtype, vname):
    shm = shared_memory.SharedMemory(name=name)
    _SHARED["shm"] = shm
    _SHARED["vol"] = Volume(np.ndarray(shape, dtype=dtype, buffer=shm.buf), name=vname)


def _work(task):
    return bricks.render_part(_SHARED["vol"], task)


def test_process_pool_over_shared_memory_matches_serial(vol):
    data = vol.data
    shm = shared_memory.SharedMemory(create=True, size=data.nbytes)
    try:
        np.ndarray(data.shape, data.dtype, buffer=shm.buf)[...] = data
        p = RenderParams(25, -35, 60, tf="mri_head", shading=True, ert=1.0)
        tasks = bricks.plan(vol, p, 7)
        ctx = mp.get_context("fork")
        with cf.ProcessPoolExecutor(2, mp_context=ctx, initializer=_attach,
                                    initargs=(shm.name, data.shape, data.dtype, vol.name)) as ex:
            parts = list(ex.map(_work, tasks))
        image = bricks.finish(vol, p, bricks.merge(parts, p, tasks[0].grid))
        assert np.abs(image - render(vol, p).image).max() <= TOL
    finally:
        shm.close()
        shm.unlink()


def test_static_load_balancing_on_the_head():
    """Bone/soft-tissue-like TF on the real head: balanced assignment keeps the busiest of
    2 workers within 1.2x of the mean work; contiguous dealing is measurably worse."""
    head = builtin_head()
    p = RenderParams(20, -30, 10, tf="mri_head", ert=1.0)
    tasks = bricks.plan(head, p, 16)
    assert sum(t.cost for t in tasks) > 0
    balanced = bricks.spread(bricks.assign(tasks, 2))
    naive = bricks.spread(bricks.assign(tasks, 2, balance=False))
    print(f"head, 16 bricks, 2 workers: spread balanced {balanced:.3f}, contiguous {naive:.3f}")
    assert balanced <= 1.2
    assert balanced <= naive


@pytest.mark.parametrize("P,nv,expect", [(7, (20, 20, 20), (7, 1, 1)), (8, (20, 20, 20), (2, 2, 2)), (27, (30, 30, 30), (3, 3, 3)),
                                         (4, (1, 64, 64), (2, 2, 1))])
def test_brick_grid(P, nv, expect):
    assert sorted(bricks.brick_grid(P, nv)) == sorted(expect)


def test_bad_brick_counts():
    with pytest.raises(ValueError, match="positive integer"):
        bricks.brick_grid(0, (4, 4, 4))
    with pytest.raises(ValueError, match="do not fit"):
        bricks.brick_grid(7, (2, 2, 2))
