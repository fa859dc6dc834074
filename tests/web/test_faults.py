"""Faults through the real stack (issue 10): the render server killed and restarted (the
web tier answers 503 meanwhile and reconnects by itself), a render over the time limit
(504, the worker replaced), an upload cut off halfway by a dead client and a killed web
tier (nothing of it is served after the restart).  A worker SIGKILLed mid-render and a
client that goes away mid-request are in tests/web/test_api.py; the render server's own
side of them in tests/server/test_render_server.py."""

from __future__ import annotations

import io
import signal
import threading
import time

import httpx
import numpy as np

from renderer.phantoms import sphere
from server.testing import SLOW, start_render_server, start_web, wait_until


def _get(web, path, **kw):
    return httpx.get(web.url + path, timeout=kw.pop("timeout", 120), **kw)


def test_render_server_killed_and_restarted_web_tier_503s_then_reconnects(tmp_path, phantom_path):
    rs = start_render_server(tmp_path / "rs", ["mri_head", phantom_path], workers=1)
    web = start_web(tmp_path, rs.socket_path, extra_env={"PERMWEB_DATA_ROOT": str(rs.data_root)})
    try:
        assert _get(web, "/api/v1/render", params={"volume": "ball32"}).status_code == 200
        rs.proc.send_signal(signal.SIGKILL)
        rs.proc.wait()
        r = _get(web, "/api/v1/render", params={"volume": "ball32"})
        assert r.status_code == 503 and int(r.headers["Retry-After"]) >= 1 and "not reachable" in r.json()["detail"]
        rs = start_render_server(tmp_path / "rs", ["mri_head", phantom_path], workers=1)  # same socket path
        r = wait_until(lambda: (x := _get(web, "/api/v1/render", params={"volume": "ball32"})).status_code == 200 and x,
                       60, "the web tier to reach the new render server", interval=0.2)
        assert r.content[:4] == b"\x89PNG" and _get(web, "/health/render").json()["pid"] == rs.status()["pid"]
    finally:
        web.stop()
        rs.stop()


def test_render_over_the_time_limit_is_504_and_the_worker_is_replaced(tmp_path, phantom_path):
    env = {"PERMWEB_RENDER_TIMEOUT": "0.3"}
    rs = start_render_server(tmp_path / "rs", ["mri_head", phantom_path], workers=1, extra_env=env)
    web = start_web(tmp_path, rs.socket_path, extra_env={"PERMWEB_DATA_ROOT": str(rs.data_root)})
    try:
        [old] = [w["pid"] for w in rs.status()["workers"]]
        t0 = time.monotonic()
        r = _get(web, "/api/v1/render", params={"volume": "mri_head", **SLOW})
        assert r.status_code == 504 and "longer than 0.3 s" in r.json()["detail"] and time.monotonic() - t0 < 60
        rs.wait_ready(exclude_pids={old})
        assert _get(web, "/api/v1/render", params={"volume": "ball32", "mode": "mip"}).status_code == 200
    finally:
        web.stop()
        rs.stop()


def test_upload_cut_off_halfway_is_never_served_after_a_restart(tmp_path, phantom_path):
    rs = start_render_server(tmp_path / "rs", ["mri_head", phantom_path], workers=1)
    env = {"PERMWEB_DATA_ROOT": str(rs.data_root)}
    web = start_web(tmp_path, rs.socket_path, extra_env=env)
    b = io.BytesIO()
    np.save(b, sphere(24)[0])
    data = b.getvalue()
    boundary = "halfway"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\nhalf\r\n--{boundary}\r\n"
            f"Content-Disposition: form-data; name=\"file\"; filename=\"h.npy\"\r\n"
            f"Content-Type: application/octet-stream\r\n\r\n").encode()
    sent = threading.Event()
    stop = threading.Event()

    def body():
        yield head + data[: len(data) // 2]
        sent.set()
        stop.wait(30)  # the client hangs here until the web tier dies under it
        raise RuntimeError("client gone")

    def client():
        try:
            httpx.post(web.url + "/api/v1/volumes", content=body(), timeout=30,
                       headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        except Exception:  # noqa: BLE001 - cut off, as intended
            pass

    t = threading.Thread(target=client)
    t.start()
    try:
        assert sent.wait(30)
        wait_until(lambda: any(p.name.startswith(".upload-") for p in rs.data_root.iterdir()), 30, "the upload to stage")
        web.proc.send_signal(signal.SIGKILL)  # the server dies mid-upload ...
        web.proc.wait()
        stop.set()  # ... and the client goes away
        t.join(30)
        rs.stop()
        rs = start_render_server(tmp_path / "rs", ["mri_head", phantom_path], workers=1)
        web = start_web(tmp_path, rs.socket_path, extra_env=env)
        names = [v["name"] for v in _get(web, "/api/v1/volumes").json()["volumes"]]
        assert names == ["mri_head", "ball32"]
        assert _get(web, "/api/v1/render", params={"volume": "half"}).status_code == 404
        assert not (rs.data_root / "half").exists()
        r = httpx.post(web.url + "/api/v1/volumes", files=[("name", (None, "half")), ("file", ("h.npy", data))], timeout=120)
        assert r.status_code == 201, r.text  # the name is free: nothing half-written holds it
    finally:
        stop.set()
        web.stop()
        rs.stop()
