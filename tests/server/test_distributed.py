"""Dask distributed backend: a real LocalCluster of worker processes on loopback."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.phantoms import shepp_logan
from renderer.pipeline import RenderParams, render
from renderer.volume import Volume

distributed = pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_cluster_render_equals_local_render(client):
    from server.distributed import DaskRenderer

    vol = Volume(shepp_logan(24), name="sl24")
    dr = DaskRenderer(client)
    dr.add_volume(vol)
    for p in (RenderParams(30, -20, 75, tf="mri_head", shading=True), RenderParams(100, 45, -10, mode="mip", filter="zoh")):
        res = dr.render("sl24", p, bricks_count=6)
        assert res.info["workers"] == 2 and res.info["bricks"] == 6
        assert np.abs(res.image - render(vol, p).image).max() <= 1e-6
    with pytest.raises(KeyError, match="was not added"):
        dr.render("nope", RenderParams())
