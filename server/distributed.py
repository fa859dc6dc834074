"""Multi-machine rendering with Dask distributed: bricks on a cluster, merged here.

The same decomposition as the local render server (:mod:`renderer.bricks`): the client
plans the frame into bricks, each Dask worker renders its bricks against its own copy of
the volume (scattered once per volume, ``broadcast=True``: one copy per worker machine,
never one per task), and the subframes - each only the brick's screen footprint - come
back to be merged by the k-d tree parallel product.

    from dask.distributed import Client
    dr = DaskRenderer(Client("tcp://10.0.0.5:8786"))   # or a LocalCluster
    dr.add_volume(volume)
    image = dr.render("mri_head", RenderParams(rx=30), bricks_count=8).image

Workers need this package installed (the tasks are plain functions of it).  Per-worker
caches (classification, octree per brick region) live in a Volume each worker builds
around its copy of the data on first use and keeps, so a second frame with the same
transfer function skips the preprocessing there too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from renderer import bricks
from renderer.pipeline import RenderParams, RenderResult, Stage
from renderer.view import make_geometry
from renderer.volume import Volume


#: On each worker: (name, token) -> Volume wrapping the scattered array (no copy), kept so
#: its caches serve the next frame.  Volumes are never pickled: each worker builds its own.
_WORKER_VOLUMES: dict[tuple[str, str], Volume] = {}


def _render_part(data: np.ndarray, meta: dict, task: bricks.BrickTask) -> bricks.Part:
    key = (meta["name"], meta["token"])
    vol = _WORKER_VOLUMES.get(key)
    if vol is None:
        vol = _WORKER_VOLUMES[key] = Volume(data, tuple(meta["spacing"]), name=meta["name"], modality=meta["modality"])
    return bricks.render_part(vol, task)


@dataclass
class DaskRenderer:
    client: object  # dask.distributed.Client

    def __post_init__(self) -> None:
        self._volumes: dict[str, tuple[Volume, tuple]] = {}

    def add_volume(self, volume: Volume) -> None:
        """Send the voxels to every worker once and build a Volume there."""
        data = self.client.scatter(volume.data, broadcast=True)
        meta = {"name": volume.name, "token": f"{id(volume):x}-{time.time_ns():x}", "spacing": list(volume.spacing),
                "modality": volume.modality}
        self._volumes[volume.name] = (volume, (data, meta))

    def render(self, name: str, params: RenderParams, bricks_count: int | None = None) -> RenderResult:
        """One frame over the cluster; ``bricks_count`` defaults to 2 per worker thread."""
        if name not in self._volumes:
            raise KeyError(f"volume {name!r} was not added to the Dask renderer")
        local, (data, meta) = self._volumes[name]
        t0 = time.perf_counter()
        if bricks_count is None:
            bricks_count = 2 * max(1, sum(self.client.nthreads().values()))
        tasks = bricks.plan(local, params, bricks_count, estimate_cost=False)
        n = len(tasks)
        futures = self.client.map(_render_part, [data] * n, [meta] * n, tasks, pure=False)
        parts = self.client.gather(futures)
        t1 = time.perf_counter()
        merged = bricks.merge(parts, params, tasks[0].grid)
        image = bricks.finish(local, params, merged)
        stages = bricks.combine_stages(parts) + [
            Stage("merge", "ran", (time.perf_counter() - t1) * 1e3, f"binary tree of {len(parts)} subframes from Dask workers")
        ]
        geom = make_geometry(local.shape, params.view, local.spacing, params.sampling)
        return RenderResult(image, stages, geom, merged.owned, merged.visited, all(p.grey for p in parts), params.ert,
                            {"bricks": len(parts), "wall_ms": (time.perf_counter() - t0) * 1e3,
                             "workers": len(self.client.nthreads())})
