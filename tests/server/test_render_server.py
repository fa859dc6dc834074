"""The real render server (`python -m server`) in a child process: shared-memory volumes,
frames equal to in-process renders, admission control, dropped clients, failures, crashes.

Small on purpose (the machine is shared): a 32^3 phantom plus the real head, 2 workers."""

from __future__ import annotations

import os
import re
import signal
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from renderer.image import encode
from renderer.pipeline import RenderParams, render
from server.protocol import Address, MsgType, pack, recv_message, request, send_message
from server.testing import SLOW, start_render_server, wait_until
from server.volumes import load_volume

@pytest.fixture(scope="module")
def rs(tmp_path_factory, phantom_path):
    srv = start_render_server(tmp_path_factory.mktemp("rs"), ["mri_head", phantom_path], workers=2, queue_length=2,
                              tcp="127.0.0.1:0")
    yield srv
    srv.stop()


def _slow_in_thread(rs, results: list, params=SLOW):
    def go():
        results.append(rs.render("mri_head", params, timeout=600))

    t = threading.Thread(target=go)
    t.start()
    return t


def test_volumes_live_in_shared_memory_once(rs):
    st = rs.status(memory=True)
    assert st["event_loop"] == "uvloop"  # the default (server/config.py); the fallback is tested below
    assert st["volumes"] == ["mri_head", "ball32"]
    mine = sorted(f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{st['pid']}-"))
    blocks = [f for f in mine if re.fullmatch(r"permweb-\d+-\d+", f)]  # the rest: derived (server.derived)
    assert len(blocks) == 2, blocks
    assert sum(os.path.getsize(f"/dev/shm/{b}") for b in blocks) == st["volume_bytes"] == 84 * 128 * 128 + 32**3 * 4
    derived = sum(os.path.getsize(f"/dev/shm/{b}") for b in mine if b not in blocks)
    procs = st["memory"]["processes"]
    assert {"parent", "worker1", "worker2"} <= set(procs)
    for label in ("worker1", "worker2"):  # each worker maps (part of) the same blocks; no private copy
        assert procs[label]["shm_rss"] <= st["volume_bytes"] + derived + 8192
    assert st["memory"]["total_pss"] < st["memory"]["total_rss"]


@pytest.mark.parametrize("volume, params, fmt, size", [
    ("mri_head", {"rx": 90.0, "tf": "mri_head", "shading": True}, "png", None),
    ("mri_head", {"ry": 30.0, "mode": "mip"}, "gif", 128),
    ("ball32", {"rx": 20.0, "ry": 40.0, "classification": "post"}, "png", 64),
])
def test_frame_equals_in_process_render(rs, phantom_path, volume, params, fmt, size):
    m = rs.render(volume, params, fmt, size)
    assert m.type == MsgType.IMAGE, m.header
    vol = load_volume("mri_head" if volume == "mri_head" else phantom_path)
    res = render(vol, RenderParams(**params))
    assert m.payload == encode(res.image, fmt, size, grey=res.grey)
    h = m.header
    assert [x["name"] for x in h["stages"]] == [x.name for x in res.stages] and "warp_composite=ran" in h["stages_header"]
    assert h["workers"] == 1 and h["worker_pids"][0] in {w["pid"] for w in rs.status()["workers"]}
    assert h["render_ms"] > 0 and h["native_shape"] == list(res.image.shape[:2])


def test_tcp_loopback_speaks_the_same_protocol(rs):
    tcp = next(a for a in rs.status()["addresses"] if a.startswith("tcp:"))
    m = request(Address.parse(tcp), MsgType.RENDER, {"volume": "ball32", "params": {"mode": "mip"}, "format": "png"}, 120)
    assert m.type == MsgType.IMAGE and m.payload[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_connection_carries_one_request_after_another(rs):
    """The web tier keeps its connections (web/client.py): renders, errors and STATUS follow
    each other on one socket, and the render server counts one connection for them."""
    before = rs.status()["stats"]["connections"]
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(120)
        s.connect(rs.socket_path)
        got = []
        for mtype, header in [(MsgType.RENDER, {"volume": "ball32", "params": {"mode": "mip"}, "format": "png"}),
                              (MsgType.RENDER, {"volume": "no_such_volume", "params": {}}),
                              (MsgType.STATUS, {}),
                              (MsgType.RENDER, {"volume": "ball32", "params": {"rx": 10.0}, "format": "png"})]:
            send_message(s, mtype, header)
            m = recv_message(s)
            got.append(m.type)
        assert got == [MsgType.IMAGE, MsgType.ERROR, MsgType.STATUS_REPLY, MsgType.IMAGE]
        assert m.payload[:8] == b"\x89PNG\r\n\x1a\n"
    assert rs.status()["stats"]["connections"] == before + 2  # that one, and this STATUS's


def test_a_byte_from_the_client_of_a_pending_render_ends_its_connection(rs):
    """One request at a time per connection: anything sent while a render is pending counts as
    the client leaving (the request is withdrawn) and the connection is closed."""
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(120)
        s.connect(rs.socket_path)
        send_message(s, MsgType.RENDER, {"volume": "mri_head", "params": SLOW, "format": "png"})
        s.sendall(b"x")
        assert recv_message(s) is None  # closed without an answer
    # the frame was dispatched at once: its worker finishes it and the result is discarded
    wait_until(lambda: all(w["state"] == "idle" for w in rs.status()["workers"]), timeout=300, what="workers idle")


def test_invalid_requests_are_answered_and_serving_goes_on(rs):
    m = rs.render("no_such_volume")
    assert m.type == MsgType.ERROR and m.header["code"] == "unknown_volume" and "ball32" in m.header["allowed"]
    m = rs.render("ball32", {"mode": "sideways"})
    assert m.type == MsgType.ERROR and m.header["code"] == "bad_params" and m.header["field"] == "mode"
    m = rs.render("ball32", {"ert": 0.0})
    assert m.header["field"] == "ert"
    m = rs.render("ball32", fmt="tiff")
    assert m.header["field"] == "format"
    # garbage on the socket: a protocol ERROR, not a dead server
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(10)
        s.connect(rs.socket_path)
        s.sendall(b"GET / HTTP/1.1\r\n\r\n")
        m = recv_message(s)
    assert m.type == MsgType.ERROR and "magic" in m.header["message"]
    assert rs.render("ball32").type == MsgType.IMAGE


def test_failed_render_in_a_worker_keeps_the_worker(rs):
    pids = {w["pid"] for w in rs.wait_ready()["workers"]}
    m = rs.render("ball32", {}, fmt="npy", size=64)  # passes admission; the worker's encode refuses it
    assert m.type == MsgType.ERROR and m.header["code"] == "bad_params" and "size" in m.header["message"]
    assert {w["pid"] for w in rs.status()["workers"]} == pids
    assert rs.render("ball32", {}, fmt="npy").type == MsgType.IMAGE


def test_full_queue_answers_busy_at_once(rs):
    rs.wait_ready()
    params = {**SLOW, "sampling": 2.0}

    def one(_):
        t0 = time.perf_counter()
        m = rs.render("mri_head", params, timeout=600)
        return m, time.perf_counter() - t0

    with ThreadPoolExecutor(8) as ex:
        out = list(ex.map(one, range(8)))
    busy = [(m, dt) for m, dt in out if m.type == MsgType.BUSY]
    done = [(m, dt) for m, dt in out if m.type == MsgType.IMAGE]
    assert len(busy) == 4 and len(done) == 4, [m.type for m, _ in out]  # 2 workers + 2 queue slots
    assert all(m.header["retry_after"] >= 1 for m, _ in busy)
    assert max(dt for _, dt in busy) < min(dt for _, dt in done)  # "busy" did not wait for a render


def test_client_gone_while_queued_is_dropped_not_rendered(rs):
    rs.wait_ready()
    before = rs.status()["stats"]
    results: list = []
    threads = [_slow_in_thread(rs, results) for _ in range(2)]
    wait_until(lambda: sum(w["state"] == "busy" for w in rs.status()["workers"]) == 2, what="both workers busy")
    with socket.socket(socket.AF_UNIX) as s:  # a third request queues ... and its client leaves
        s.connect(rs.socket_path)
        send_message(s, MsgType.RENDER, {"volume": "mri_head", "params": {"rx": 1.0}, "format": "png"})
        wait_until(lambda: rs.status()["queue"]["waiting"] == 1, what="queued")
    wait_until(lambda: rs.status()["stats"].get("dropped", 0) == before.get("dropped", 0) + 1, what="dropped")
    assert rs.status()["queue"]["waiting"] == 0
    for t in threads:
        t.join()
    assert [m.type for m in results] == [MsgType.IMAGE, MsgType.IMAGE]
    after = rs.status()["stats"]
    assert after.get("rendered", 0) == before.get("rendered", 0) + 2  # the dropped one never reached a worker


def test_killed_worker_is_replaced_and_its_request_retried(rs):
    rs.wait_ready()
    crashed = rs.status()["stats"].get("crashed", 0)
    results: list = []
    t = _slow_in_thread(rs, results)
    victim = wait_until(lambda: next((w["pid"] for w in rs.status()["workers"] if w["state"] == "busy"), None), what="busy worker")
    os.kill(victim, signal.SIGKILL)
    t.join()
    [m] = results
    assert m.type == MsgType.IMAGE and m.header["attempts"] == 2 and m.header["pid"] != victim
    st = rs.wait_ready(exclude_pids={victim})
    assert victim not in {w["pid"] for w in st["workers"]} and len(st["workers"]) == 2
    assert st["stats"]["crashed"] == crashed + 1
    assert rs.render("ball32", {"rz": 10.0}).type == MsgType.IMAGE


def test_timeout_kills_and_replaces_the_worker_and_shutdown_cleans_up(tmp_path, phantom_path):
    srv = start_render_server(tmp_path, ["mri_head", phantom_path], workers=1, queue_length=1,
                              extra_env={"PERMWEB_RENDER_TIMEOUT": "0.3"})
    try:
        pid = srv.status()["pid"]
        [old] = [w["pid"] for w in srv.status()["workers"]]
        m = srv.render("mri_head", SLOW)
        assert m.type == MsgType.ERROR and m.header["code"] == "timeout"
        srv.wait_ready(exclude_pids={old})
        assert srv.render("ball32", {"mode": "mip"}).type == MsgType.IMAGE
    finally:
        srv.stop()
    assert srv.proc.returncode == 0
    assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{pid}-")]
    assert not os.path.exists(srv.socket_path)


def test_stdlib_event_loop_fallback_serves_forks_and_stops_cleanly(tmp_path, phantom_path):
    """PERMWEB_EVENT_LOOP=asyncio: both tiers on the standard library's loop; a killed
    worker is forked again from inside it, and the stop leaves no block or socket behind."""
    import httpx

    from server.testing import running_stack

    env = {"PERMWEB_EVENT_LOOP": "asyncio"}
    with running_stack(tmp_path, [phantom_path], workers=1, extra_env=env) as (srv, web):
        pid = srv.status()["pid"]
        assert srv.status()["event_loop"] == "asyncio"
        [old] = [w["pid"] for w in srv.status()["workers"]]
        os.kill(old, signal.SIGKILL)
        srv.wait_ready(exclude_pids={old})
        r = httpx.get(f"{web.url}/api/v1/render", params={"volume": "ball32", "mode": "mip"}, timeout=120)
        assert r.status_code == 200 and r.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert srv.proc.returncode == 0 and web.proc.returncode == 0
    assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{pid}-")]
    assert not os.path.exists(srv.socket_path)


def test_version_mismatch_is_refused_politely(rs):
    frame = bytearray(pack(MsgType.STATUS, {}))
    frame[4] = 9
    with socket.socket(socket.AF_UNIX) as s:
        s.settimeout(10)
        s.connect(rs.socket_path)
        s.sendall(bytes(frame))
        m = recv_message(s)
    assert m.type == MsgType.ERROR and m.header["code"] == "version"


def test_attach_by_name_maps_the_same_block_read_only():
    from server.shm import SharedVolume, share

    sv = share(load_volume("mri_head"), index=900 + os.getpid() % 1000)
    try:
        other = SharedVolume.attach(sv.descriptor())
        a = other.array
        assert np.array_equal(a, sv.array) and not a.flags.writeable
        assert other.volume().stats == sv.stats
        del a
        other.close()
    finally:
        sv.close()
    assert not os.path.exists(f"/dev/shm/{sv.shm.name}")


def test_split_auto_cuts_a_lone_request_into_bricks_and_queues_into_frames(tmp_path, phantom_path):
    from PIL import Image
    import io

    srv = start_render_server(tmp_path, ["mri_head", phantom_path], workers=2, queue_length=8,
                              extra_env={"PERMWEB_SPLIT": "auto"})
    try:
        assert srv.status()["split"] == "auto"
        vol = load_volume("mri_head")
        # ert 1: bricks terminate their own rays, so only without early termination are they
        # the frame within 1e-6 (renderer/bricks.py)
        for params in ({"rx": 90.0, "tf": "mri_head", "shading": True, "ert": 1.0}, {"ry": 30.0, "mode": "mip"},
                       {"rz": 20.0, "classification": "post", "tf": "mri_head", "ert": 1.0}):
            m = srv.render("mri_head", params, "png", 128)
            assert m.type == MsgType.IMAGE, m.header
            assert m.header["workers"] == 2 and len(set(m.header["worker_pids"])) == 2
            assert "merge=ran" in m.header["stages_header"]
            res = render(vol, RenderParams(**params))
            ref = np.asarray(Image.open(io.BytesIO(encode(res.image, "png", 128, grey=res.grey))).convert("RGB"), int)
            got = np.asarray(Image.open(io.BytesIO(m.payload)).convert("RGB"), int)
            assert np.abs(ref - got).max() <= 1  # bricks equal the frame within 1e-6 before rounding
        with ThreadPoolExecutor(6) as ex:
            out = list(ex.map(lambda i: srv.render("mri_head", {**SLOW, "sampling": 2.0, "ry": float(i)}), range(6)))
        assert all(m.type == MsgType.IMAGE for m in out)
        assert 1 in {m.header["workers"] for m in out}  # with requests waiting: one whole frame per worker
    finally:
        srv.stop()
