"""Local fork workers vs a Dask LocalCluster holding the bricks (docs/scaling.md).

    python bench/bench_dask.py [--frames 5] [--quick]

Per volume (3-D Shepp-Logan uint8, 256^3 and 512x512x256 - the second is the 256^3 one
repeated 2x in x and y), tf "grey", composite, defaults otherwise, W = 2 workers of one
thread, P = 2 bricks (one per worker), the same views, interleaved:

* ``fork``: bench_mimd.BrickFrames - 2 forked single-process pools over one shared-memory
  copy, subframes pickled back, merged here (the render server's ``split=auto`` path);
* ``dask/client``: server.distributed.DaskRenderer on LocalCluster(processes=True), bricks
  resident on their worker, subframes gathered and merged here;
* ``dask/cluster``: the same, the k-d tree merge and finish as tasks on the workers.

Reported per frame: wall ms, the slowest worker's render ms (PPS + warp of its bricks),
merge ms, the rest (scheduling + transfer + pickling: wall - slowest worker - merge), bytes
moved (fork: the pickled subframes; Dask: to the client + between workers, from the
workers' own transfer logs).  Then the spread (slowest / fastest worker) over views with
the placement fixed, replicas=1 and per-view balancing on vs off (P = 4).  Ratios are to
``fork`` in the same run; the machine line and the effective cores are printed first.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.bench_mimd import BrickFrames, shared, worker_pools  # noqa: E402
from bench.common import fmt_table, median  # noqa: E402
from bench.machine import describe, describe_load  # noqa: E402
from renderer.phantoms import shepp_logan  # noqa: E402
from renderer.pipeline import RenderParams  # noqa: E402
from renderer.volume import Volume  # noqa: E402


def volumes(quick: bool):
    a = (shepp_logan(128 if quick else 256) * 255).astype(np.uint8)
    yield Volume(a, name=f"sl{a.shape[0]}")
    b = np.repeat(np.repeat(a, 2, axis=1), 2, axis=2)
    yield Volume(np.ascontiguousarray(b), name="sl{}x{}x{}".format(*b.shape[::-1]))


def view(k: int) -> tuple[float, float, float]:
    return (30.0, 20.0 + 9.0 * k, 10.0)


def measure(vol: Volume, client, frames: int) -> list[dict]:
    from server.distributed import DaskRenderer

    base = RenderParams(tf="grey")
    dr = DaskRenderer(client, replicas=0)
    t0 = time.perf_counter()
    dr.add_volume(vol, bricks_count=2)
    scatter_ms = (time.perf_counter() - t0) * 1e3
    rows = {"fork": [], "dask/client": [], "dask/cluster": []}
    with shared(vol) as sv, worker_pools(sv, 2) as pools:
        bf = BrickFrames(vol, pools, base, bricks_per_worker=1, out_size=None, views=view)
        for k in range(-1, frames):
            p = base.with_(rx=view(k)[0], ry=view(k)[1], rz=view(k)[2])
            t = time.perf_counter()
            r = bf(k)
            wall = (time.perf_counter() - t) * 1e3
            if k >= 0:  # bytes: the same plan's subframes as dask/client (filled in below)
                rows["fork"].append({"wall": wall, "render": max(r["busy"]), "merge": r["merge_ms"], "bytes": 0,
                                     "image": r["image"]})
            for merge in ("client", "cluster"):
                t = time.perf_counter()
                res = dr.render(vol.name, p, merge=merge, measure=True)
                wall = (time.perf_counter() - t) * 1e3
                if k < 0:
                    continue
                i = res.info
                mms = [s.ms for s in res.stages if s.name == "merge"][0]
                rows[f"dask/{merge}"].append({
                    "wall": i["frame_ms"], "render": max(i["per_worker_ms"].values()),
                    "merge": mms if merge == "client" else 0.0,
                    "merge_tasks": mms if merge == "cluster" else 0.0,
                    "bytes": i["bytes_to_client"] + (i["bytes_between_workers"] or 0), "image": res.image})
    for f, c in zip(rows["fork"], rows["dask/client"]):
        f["bytes"] = c["bytes"]  # the same P bricks' subframes, pickled over the pools' pipes
    dr.drop_volume(vol.name)
    out = []
    for name, rs in rows.items():
        wall = median([r["wall"] for r in rs])
        ren = median([r["render"] for r in rs])
        mer = median([r["merge"] for r in rs])
        out.append({"volume": vol.name, "config": name, "wall_ms": wall, "render_ms": ren, "merge_ms": mer,
                    "merge_tasks_ms": median([r.get("merge_tasks", 0.0) for r in rs]),
                    "rest_ms": wall - ren - mer, "bytes": median([r["bytes"] for r in rs]), "scatter_ms": scatter_ms,
                    "max_diff": float(max(np.abs(a["image"] - b["image"]).max()
                                          for a, b in zip(rs, rows["fork"])))})
    return out


def spread(vol: Volume, client, views: int, step: float) -> list[dict]:
    """Slowest / fastest worker per view, placement fixed (P = 4, replicas 1): balancing off
    vs on; the view turns ``step`` degrees (about x, and 2.5 x that about y) per frame."""
    from server.distributed import DaskRenderer

    out = []
    for balance in (False, True):
        dr = DaskRenderer(client, replicas=1, balance=balance)  # the default is balance=False
        dr.add_volume(vol, bricks_count=4)
        base = RenderParams(tf="grey")
        dr.render(vol.name, base.with_(rx=0, ry=0, rz=0))  # warm
        for k in range(views):
            v = (step * k, 2.5 * step * k, 0.0)
            res = dr.render(vol.name, base.with_(rx=v[0], ry=v[1], rz=v[2]))
            out.append({"balance": balance, "view": v, "spread": res.info["spread"], "wall_ms": res.info["frame_ms"]})
        dr.drop_volume(vol.name)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="128^3 and 256x256x128 instead")
    ap.add_argument("--spread-only", action="store_true", help="only the spread per view (256^3 or --quick 128^3)")
    ns = ap.parse_args(argv)
    from dask import distributed

    print(describe())
    print(describe_load())
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=50)
    client = distributed.Client(cluster)
    try:
        rows = []
        vols = list(volumes(ns.quick))
        for vol in [] if ns.spread_only else vols:
            rows += measure(vol, client, ns.frames)
        base = {r["volume"]: r["wall_ms"] for r in rows if r["config"] == "fork"}
        if rows:
            print(fmt_table(["volume", "config", "wall ms", "x fork", "slowest worker render ms", "client merge ms",
                         "merge tasks ms", "rest ms", "bytes moved / frame", "scatter ms (once)", "max |diff| vs fork"],
                        [[r["volume"], r["config"], r["wall_ms"], r["wall_ms"] / base[r["volume"]], r["render_ms"],
                          r["merge_ms"], r["merge_tasks_ms"], r["rest_ms"], int(r["bytes"]),
                          r["scatter_ms"] if r["config"] != "fork" else "", r["max_diff"]] for r in rows], md=True))
        for step in (16.0, 2.0):  # views far apart; an interactive drag
            sp = spread(vols[0], client, 8, step)
            print(f"view step {step:g} deg")
            print(fmt_table(["balance", "view", "spread slowest/fastest", "wall ms"],
                            [[r["balance"], r["view"], r["spread"], r["wall_ms"]] for r in sp], md=True))
            for b in (False, True):
                s = [r["spread"] for r in sp if r["balance"] is b]
                w = [r["wall_ms"] for r in sp if r["balance"] is b]
                print(f"step {step:g}, balance={b}: spread median {median(s):.2f}, max {max(s):.2f}; "
                      f"wall median {median(w):.0f} ms")
        print(describe_load())
    finally:
        client.close()
        cluster.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
