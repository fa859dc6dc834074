"""Dask distributed backend: a real LocalCluster of worker processes on loopback."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.phantoms import shepp_logan
from renderer.pipeline import RenderParams, render
from renderer.volume import Volume

from tests.conftest import importable, require


@pytest.fixture(scope="module")
def client():
    require(importable("dask.distributed"), "Dask distributed", ".venv/bin/pip install -e '.[dist]'")
    from dask import distributed

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _worker_volume_keys():
    """On a Dask worker: the (name, token) keys of the Volumes its brick tasks have built."""
    from server import distributed as backend

    return sorted(backend._WORKER_VOLUMES)  # noqa: SLF001


def test_cluster_render_equals_local_render(client):
    from dask.distributed import get_task_stream

    from server.distributed import DaskRenderer

    vol = Volume(shepp_logan(24), name="sl24")
    dr = DaskRenderer(client)
    dr.add_volume(vol)
    workers = set(client.scheduler_info()["workers"])
    assert len(workers) == 2
    # ert 1: bricks terminate their own rays, so only without early termination are they
    # the frame within 1e-6 (renderer/bricks.py)
    for p in (RenderParams(30, -20, 75, tf="mri_head", shading=True, ert=1.0),
              RenderParams(100, 45, -10, mode="mip", filter="zoh")):
        with get_task_stream(client) as ts:
            res = dr.render("sl24", p, bricks_count=6)
        assert res.info["workers"] == 2 and res.info["bricks"] == 6
        assert np.abs(res.image - render(vol, p).image).max() <= 1e-6
        # the scheduler's record of who ran what: all 6 brick tasks ran, on both workers
        bricks_by = [t["worker"] for t in ts.data if "_render_part" in str(t["key"])]
        assert len(bricks_by) == 6, ts.data
        assert set(bricks_by) == workers, bricks_by
    # and each worker process holds the Volume its brick tasks built around its scattered copy
    held = client.run(_worker_volume_keys)
    assert set(held) == workers
    for addr, keys in held.items():
        assert [k[0] for k in keys] == ["sl24"], (addr, keys)
    with pytest.raises(KeyError, match="was not added"):
        dr.render("nope", RenderParams())
