"""The render server on a Dask cluster of spawned `dask scheduler` + `dask worker` processes
(`python -m server --dask tcp://...`): images equal the local render, quality=auto,
uploads bricked and scattered, STATUS / health, 503 when the cluster is gone and images again when it is back; and without
the flag Dask is never imported."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from renderer.pipeline import render
from server.protocol import MsgType
from server.scene import params_from_json
from server.testing import _terminate, free_port, start_render_server, wait_until

from tests.conftest import importable, require
from tests.server.dask_hold import hold_worker

TOL = 1e-6  # bricks merged = the frame within 1e-6 with ert 1 (renderer/bricks.py)
CONNECT_TIMEOUT = 3.0  # PERMWEB_DASK_CONNECT_TIMEOUT of the render server under test


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """`dask scheduler` and `dask worker --nworkers 2` as child processes on loopback."""
    require(importable("dask.distributed") and shutil.which("dask", path=os.path.dirname(sys.executable)) is not None,
            "Dask distributed (the `dask` command)", ".venv/bin/pip install -e '.[dist]'")
    tmp = tmp_path_factory.mktemp("dask")
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = {"address": addr, "tmp": tmp, "logs": []}

    def spawn() -> None:
        """(Re)start the scheduler on ``addr`` and its two workers (the same commands as the README's)."""
        dask = os.path.join(os.path.dirname(sys.executable), "dask")
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
        logs = [open(tmp / n, "ab") for n in ("scheduler.log", "worker.log")]
        procs["logs"] += logs
        procs["scheduler"] = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                               "--no-dashboard"], stdout=logs[0], stderr=subprocess.STDOUT, env=env)
        procs["workers"] = subprocess.Popen([dask, "worker", addr, "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
                                             "--host", "127.0.0.1", "--memory-limit", "0"], stdout=logs[1],
                                            stderr=subprocess.STDOUT, env=env, cwd=str(Path(__file__).resolve().parents[2]))

    spawn()
    procs["spawn"] = spawn
    from distributed import Client

    client = Client(addr, timeout=30, set_as_default=False)
    try:
        client.wait_for_workers(2, timeout=60)
        from server import dask_tasks

        client.run(dask_tasks.warm_up, ["|u1", "<f4"])  # the render server does the same for its volumes
        yield {**procs, "client": client, "procs": procs}
    finally:
        client.close()
        for k in ("workers", "scheduler"):
            _terminate(procs[k])
        for f in procs["logs"]:
            f.close()


@pytest.fixture(scope="module")
def dask_server(dask_cluster, tmp_path_factory, phantom_path):
    tmp = tmp_path_factory.mktemp("rs-dask")
    rs = start_render_server(tmp, [phantom_path], workers=2, extra_args=["--dask", dask_cluster["address"]],
                             extra_env={"PERMWEB_DASK_CONNECT_TIMEOUT": str(CONNECT_TIMEOUT),
                                        # quality=auto is checked to work here, not calibrated well: one frame, one angle
                                        "PERMWEB_CALIBRATION_FRAMES": "1", "PERMWEB_CALIBRATION_ANGLES": "1"})
    try:
        yield rs
    finally:
        rs.stop()


@pytest.fixture(scope="module")
def dask_web(dask_server, tmp_path_factory):
    """The web tier (uvicorn, `permweb web`) in front of the --dask render server."""
    from server.testing import start_web

    web = start_web(tmp_path_factory.mktemp("web-dask"), dask_server.socket_path,
                    extra_env={"PERMWEB_DATA_ROOT": str(dask_server.data_root)})
    try:
        yield web
    finally:
        web.stop()


def _image(m):
    assert m.type == MsgType.IMAGE, m.header
    return np.load(io.BytesIO(m.payload))


def test_spawned_cluster_holds_only_its_bricks_and_renders_the_local_image(dask_cluster, phantom_path):
    from server.distributed import DaskRenderer
    from server.volumes import load_volume

    vol = load_volume(phantom_path)
    # ghosts for sampling >= 1 (11 voxels a side): the default's, for the drafts' 0.5, is 18 -
    # more than half of this 32³ phantom's brick, so each worker would hold all of it
    dr = DaskRenderer(dask_cluster["client"], merge="cluster", min_sampling=1.0)
    pl = dr.add_volume(vol)
    p = params_from_json({"rx": 25, "ry": -40, "tf": "mri_head", "shading": True, "ert": 1.0}, vol.stats)
    assert np.abs(dr.render(vol.name, p).image - render(vol, p).image).max() <= TOL
    held = dr.resident()
    assert len(held) == 2
    for addr, h in held.items():  # each worker's own store: its one brick (half + ghost), not the volume
        mine = [b for b in pl.bricks if b.holders == [addr]]
        assert sum(h["bricks"].values()) == sum(b.box_voxels for b in mine) * vol.data.itemsize
        assert sum(h["bricks"].values()) < vol.data.nbytes
    dr.drop_volume(vol.name)


def test_frames_through_the_service_equal_the_local_render(dask_server, phantom_path):
    from server.volumes import load_volume

    vol = load_volume(phantom_path)
    st = dask_server.status()
    assert st["ready"] == 2 and st["dask"]["reachable"] and st["dask"]["workers"] == 2
    name = Path(phantom_path).stem
    for params in ({"rx": 30, "ry": -20, "rz": 75, "tf": "mri_head", "shading": True, "ert": 1.0},
                   {"rx": 100, "ry": 45, "mode": "mip", "filter": "zoh"},
                   {"rx": -60, "ry": 10, "classification": "post", "ert": 1.0, "sampling": 0.5}):
        m = dask_server.render(name, params, fmt="npy")
        ref = render(vol, params_from_json(params, vol.stats)).image
        assert np.abs(_image(m) - ref).max() <= TOL, params
        assert m.header["job"] == "frame" and m.header["dask_workers"] == 2 and m.header["bricks"] == 2
    png = dask_server.render(name, {"rx": 10}, fmt="png", size=64)
    assert png.type == MsgType.IMAGE and png.payload[:4] == b"\x89PNG"
    bad = dask_server.render(name, {"filter": "cubic"})
    assert bad.type == MsgType.ERROR and bad.header["field"] == "filter"


def test_web_tier_in_front_of_the_cluster(dask_web, phantom_path):
    import httpx

    name = Path(phantom_path).stem
    r = httpx.get(dask_web.url + "/api/v1/render", params={"volume": name, "rx": 10, "size": 64}, timeout=60)
    assert r.status_code == 200 and r.content[:4] == b"\x89PNG", r.text
    h = httpx.get(dask_web.url + "/health/render", timeout=10)
    assert h.status_code == 200 and h.json()["status"] == "ready" and h.json()["dask"]["workers"] == 2
    bad = httpx.get(dask_web.url + "/api/v1/render", params={"volume": name, "filter": "cubic"}, timeout=60)
    assert bad.status_code == 422 and "filter" in bad.text


def test_quality_auto_on_the_cluster(dask_server, phantom_path):
    name = Path(phantom_path).stem
    m = dask_server.call(MsgType.RENDER, {"volume": name, "params": {"rx": 20}, "format": "png",
                                          "quality": {"budget_ms": 5000}}, timeout=300)
    assert m.type == MsgType.IMAGE, m.header
    assert m.header["calibrated"] is True and "setting" in m.header["quality"]


def test_upload_is_bricked_and_scattered(dask_server, dask_cluster):
    from renderer.phantoms import sphere
    from server.storage import Storage
    from renderer.volume import Volume

    a = (sphere(30)[0] * 180).astype(np.uint8)
    buf = io.BytesIO()
    np.save(buf, a)
    Storage(dask_server.data_root).save("up30", buf.getvalue())
    added = dask_server.call(MsgType.ADD_VOLUME, {"name": "up30"})
    assert added.type == MsgType.VOLUME_ADDED, added.header
    p = {"rx": 40, "ry": 10, "ert": 1.0}
    ref = render(Volume(a), params_from_json(p, Volume(a).stats)).image
    assert np.abs(_image(dask_server.render("up30", p, fmt="npy")) - ref).max() <= TOL
    held = wait_until(lambda: dask_server.status()["dask"].get("placements", {}).get("up30"), 10, "up30 placed")
    assert held["bricks"] == 2 and len({h[0] for h in held["holders"]}) == 2  # one brick on each worker
    assert dask_server.call(MsgType.DROP_VOLUME, {"name": "up30"}).type == MsgType.VOLUME_DROPPED


def test_worker_lost_mid_frame_through_the_service_then_the_next_frame(dask_server, dask_cluster, phantom_path):
    """SIGKILL one `dask worker` process while the service's frame waits on it: the frame is
    recomputed (its brick re-scattered from the render server's copy); the next frame, on
    the restarted worker too, is an image equal to the local render."""
    import signal
    import threading

    from server.volumes import load_volume

    from server import dask_tasks

    vol = load_volume(phantom_path)
    name = Path(phantom_path).stem
    client = dask_cluster["client"]
    pids = client.run(os.getpid)
    victim = sorted(pids)[0]
    # deterministic: the victim's one thread is held by a task waiting on an Event, so the
    # service's brick task pinned there queues behind it and the frame cannot end before the kill
    blocker, gate = hold_worker(client, victim)
    out = {}
    p0 = {"rx": 20, "ry": 30, "ert": 1.0}
    th = threading.Thread(target=lambda: out.update(m=dask_server.render(name, p0, fmt="npy", timeout=120)))
    th.start()
    wait_until(lambda: any(str(k).startswith("permweb-render-") for k in client.processing([victim]).get(victim, ())),
               30, "the frame's brick task queued on the victim", 0.01)
    assert th.is_alive()
    os.kill(pids[victim], signal.SIGKILL)
    th.join(120)
    gate.set()
    client.cancel([blocker])
    m = out["m"]
    # the victim died with the brick task waiting on it: the service re-scattered that brick
    # to the surviving worker and rendered the frame again (its second attempt)
    assert m.type == MsgType.IMAGE, m.header
    assert np.abs(_image(m) - render(vol, params_from_json(p0, vol.stats)).image).max() <= TOL
    assert m.header["dask_attempts"] == 2
    client.wait_for_workers(2, timeout=30)  # the nanny restarted it (another address)
    new = [a for a in client.scheduler_info()["workers"] if a not in pids]
    assert new
    p = {"rx": 33, "ry": 12, "ert": 1.0}
    nxt = dask_server.render(name, p, fmt="npy")  # the service warms the new worker up before this frame
    assert nxt.type == MsgType.IMAGE, nxt.header
    assert np.abs(_image(nxt) - render(vol, params_from_json(p, vol.stats)).image).max() <= TOL
    client.run(dask_tasks.warm_up, ["|u1", "<f4"], workers=new)  # (cheap if so) for the tests after this


def test_cluster_gone_answers_503_at_once_then_it_comes_back(dask_server, dask_web, dask_cluster, phantom_path):
    import httpx

    name = Path(phantom_path).stem
    assert dask_server.render(name, {"rx": 5}).type == MsgType.IMAGE
    _terminate(dask_cluster["procs"]["workers"])
    _terminate(dask_cluster["procs"]["scheduler"])
    m = dask_server.render(name, {"rx": 7}, timeout=60)  # this one may find out the slow way
    assert m.type == MsgType.ERROR and m.header["code"] == "worker_crashed", m.header  # web tier: 503
    assert "Dask cluster" in m.header["message"]
    st = wait_until(lambda: (s := dask_server.status())["ready"] == 0 and s, 10, "ready 0")
    assert st["dask"]["reachable"] is False
    assert httpx.get(dask_web.url + "/health/render", timeout=10).json()["status"] == "starting"
    # known unreachable: every request is answered 503 + Retry-After at once, none waits for a
    # connection attempt (those are the monitor's) - 10 at the same time, all answered within
    # 2 x the connect timeout together, where one connection attempt each would take 10 x
    with ThreadPoolExecutor(10) as pool:
        t0 = time.monotonic()
        rs = list(pool.map(lambda i: httpx.get(dask_web.url + "/api/v1/render", params={"volume": name, "rx": 9 + i},
                                               timeout=60), range(10)))
        took = time.monotonic() - t0
    assert len(rs) == 10
    assert all(r.status_code == 503 and "Retry-After" in r.headers for r in rs), [(r.status_code, r.text) for r in rs]
    assert any("Dask cluster" in r.text or "Dask scheduler" in r.text for r in rs), [r.text for r in rs]
    assert took < 2 * CONNECT_TIMEOUT, took
    # the cluster comes back (new, empty workers): the bricks are scattered again and frames succeed
    dask_cluster["procs"]["spawn"]()
    from server.volumes import load_volume

    vol = load_volume(phantom_path)
    p = {"rx": 21, "ry": 8, "ert": 1.0}
    m = wait_until(lambda: (r := dask_server.render(name, p, fmt="npy")).type == MsgType.IMAGE and r, 90,
                   "an image from the restarted cluster", 0.5)
    assert np.abs(_image(m) - render(vol, params_from_json(p, vol.stats)).image).max() <= TOL
    assert wait_until(lambda: dask_server.status()["ready"] == 2, 10, "ready again")
    assert dask_server.proc.poll() is None  # and the render server keeps serving


def test_without_the_flag_dask_is_never_imported():
    code = ("import sys; import server.render_server, server.scheduler, server.cli, web.main; "
            "from server.config import Settings; from server.render_server import RenderServer; "
            "RenderServer(Settings(workers=1)); "
            "bad = [m for m in ('distributed', 'dask') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_dask_flag_and_setting_are_one_field():
    import argparse

    from server.cli import add_server_options, settings_from_args

    ap = argparse.ArgumentParser()
    add_server_options(ap)
    s = settings_from_args(ap.parse_args(["--dask", "tcp://10.0.0.5:8786", "--dask-replicas", "1"]))
    assert (s.dask_scheduler, s.dask_replicas) == ("tcp://10.0.0.5:8786", 1)
    with pytest.raises(SystemExit):
        ap.parse_args(["--dask-merge", "nowhere"])
    with pytest.raises(ValueError, match="dask_scheduler"):
        settings_from_args(ap.parse_args(["--dask", "10.0.0.5"]))
