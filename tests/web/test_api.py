"""The web tier end to end over HTTP (httpx) against real processes: the form, PNG and GIF
equal to `permweb render`, concurrency, validation, unreachable / busy render server,
client disconnects, and a worker killed mid-frame."""

from __future__ import annotations

import asyncio
import dataclasses
import io
import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import numpy as np
import pytest
from PIL import Image

from renderer.pipeline import PARAM_CHOICES, RenderParams
from server.testing import SLOW

HEAD = {"volume": "mri_head", "rx": 90, "tf": "mri_head", "shading": True, "size": 256}


def _get(web, path, **kw):
    return httpx.get(web.url + path, timeout=kw.pop("timeout", 300), **kw)


def _cli_render(tmp_path, suffix, args):
    out = tmp_path / f"cli.{suffix}"
    cmd = [sys.executable, "-m", "web.cli", "render", *args, "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    return out.read_bytes()


def _pixels(data: bytes) -> np.ndarray:
    im = Image.open(io.BytesIO(data))
    im.load()
    return np.asarray(im.convert("RGB"))


# ---- the form ----------------------------------------------------------------------------


def test_form_is_generated_from_the_registries(stack):
    _, web = stack
    r = _get(web, "/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    for name, choices in PARAM_CHOICES.items():
        assert f'name="{name}"' in page
        for c in choices:
            assert f"<option>{c}</option>" in page or f"<option selected>{c}</option>" in page
    for f in dataclasses.fields(RenderParams):
        assert f'name="{f.name}"' in page, f.name  # incl. octree_threshold once the renderer has it
    for name in ("volume", "size", "format"):
        assert f'name="{name}"' in page
    assert "<option selected>mri_head</option>" in page and "<option>ball32</option>" in page
    assert 'id="render-button"' in page and "Render</button>" in page
    for js in ("app.js", "viewer.js", "turntable.js"):
        assert _get(web, "/static/" + js).status_code == 200 and f'src="/static/{js}"' in page
    assert "X-Render-Ms" in _get(web, "/static/viewer.js").text  # the page shows render time and stages


# ---- images ------------------------------------------------------------------------------


def test_png_equals_cli_render(stack, tmp_path):
    _, web = stack
    r = _get(web, "/api/v1/render", params=HEAD)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    cli = _cli_render(tmp_path, "png", ["--volume", "mri_head", "--rx", "90", "--tf", "mri_head", "--shading", "--size", "256"])
    assert r.content == cli
    assert np.array_equal(_pixels(r.content), _pixels(cli))
    assert max(Image.open(io.BytesIO(r.content)).size) == 256
    assert float(r.headers["X-Render-Ms"]) > 0
    assert "warp_composite=ran" in r.headers["X-Stages"] and "gradient=" in r.headers["X-Stages"]
    assert r.headers["X-Workers"] == "1"


def test_gif_equals_cli_render_after_palette_mapping(stack, tmp_path):
    _, web = stack
    r = httpx.post(web.url + "/api/v1/render", json={**HEAD, "format": "gif"}, timeout=300)
    assert r.status_code == 200 and r.headers["content-type"] == "image/gif"
    cli = _cli_render(tmp_path, "gif", ["--volume", "mri_head", "--rx", "90", "--tf", "mri_head", "--shading", "--size", "256"])
    assert np.array_equal(_pixels(r.content), _pixels(cli))


def test_grey_gif_keeps_every_grey_of_the_png(stack):
    _, web = stack
    q = {"volume": "mri_head", "ry": 30, "mode": "mip", "size": 256}
    png = _get(web, "/api/v1/render", params=q)
    gif = _get(web, "/api/v1/render", params={**q, "format": "gif"})
    g = Image.open(io.BytesIO(gif.content))
    assert g.mode == "P"
    assert np.array_equal(np.asarray(g.convert("L")), np.asarray(Image.open(io.BytesIO(png.content)).convert("L")))


def test_get_and_post_take_the_same_names_and_give_the_same_image(stack):
    _, web = stack
    q = {"volume": "ball32", "rx": 15, "ry": -40, "mode": "composite", "classification": "post", "filter": "zoh",
         "tf": "grey", "size": 96, "format": "png"}
    a = _get(web, "/api/v1/render", params=q)
    b = httpx.post(web.url + "/api/v1/render", json=q, timeout=300)
    assert a.status_code == b.status_code == 200 and a.content == b.content


def test_eight_concurrent_requests_all_succeed(stack):
    _, web = stack

    async def go():
        async with httpx.AsyncClient(base_url=web.url, timeout=300) as c:
            return await asyncio.gather(*[
                c.get("/api/v1/render", params={"volume": "mri_head", "ry": 10 * i, "size": 128, "format": "png" if i % 2 else "gif"})
                for i in range(8)])

    rs = asyncio.run(go())
    assert [r.status_code for r in rs] == [200] * 8
    for r in rs:
        assert max(Image.open(io.BytesIO(r.content)).size) == 128


# ---- validation --------------------------------------------------------------------------


@pytest.mark.parametrize("params, field", [
    ({"mode": "sideways"}, "mode"),
    ({"filter": "cubic"}, "filter"),
    ({"classification": "during"}, "classification"),
    ({"tf": "rainbow"}, "tf"),
    ({"ert": 0}, "ert"),
    ({"sampling": 9}, "sampling"),
    ({"ka": -1}, "ka"),
    ({"rx": "nan"}, "rx"),
    ({"size": 8}, "size"),
    ({"size": 4096}, "size"),
    ({"format": "tiff"}, "format"),
    ({"rotx": 30}, "rotx"),
])
def test_bad_parameters_are_422_naming_the_field(stack, params, field):
    _, web = stack
    for r in (_get(web, "/api/v1/render", params=params),
              httpx.post(web.url + "/api/v1/render", json=params, timeout=60)):
        assert r.status_code == 422, r.text
        body = r.json()
        assert field in [e["field"] for e in body["detail"]] and field in body["message"]
        err = next(e for e in body["detail"] if e["field"] == field)
        if field in PARAM_CHOICES:
            assert err["allowed"] == list(PARAM_CHOICES[field])
        assert "Traceback" not in r.text


def test_unknown_volume_is_404(stack):
    _, web = stack
    r = _get(web, "/api/v1/render", params={"volume": "no_such_head"})
    assert r.status_code == 404 and "no_such_head" in r.json()["detail"] and "mri_head" in r.json()["allowed"]


# ---- volumes, health, docs ---------------------------------------------------------------


def test_volumes_health_and_docs(stack):
    rs, web = stack
    vols = {v["name"]: v for v in _get(web, "/api/v1/volumes").json()["volumes"]}
    head = vols["mri_head"]
    assert head["shape"] == [84, 128, 128] and head["dtype"] == "uint8" and head["spacing"] == [1.946, 2.0, 2.0]
    assert head["value_range"][0] < head["value_range"][1] and head["modality"] == "MRI"
    assert {p["name"] for p in head["presets"]} <= set(PARAM_CHOICES["tf"]) and head["presets"][0]["recommended"]
    assert vols["ball32"]["dtype"] == "float32"
    assert _get(web, "/health").json()["status"] == "ok"
    h = _get(web, "/health/render")
    assert h.status_code == 200 and h.json()["status"] == "ready" and h.json()["ready"] == 2
    assert _get(web, "/docs").status_code == 200
    spec = _get(web, "/openapi.json").json()
    ops = spec["paths"]["/api/v1/render"]
    assert {"get", "post"} <= set(ops)
    assert {p["name"] for p in ops["get"]["parameters"]} >= {f.name for f in dataclasses.fields(RenderParams)} | {"volume", "size", "format"}


# ---- failures ----------------------------------------------------------------------------


def test_worker_killed_mid_frame_is_replaced_and_the_next_request_succeeds(own_stack):
    rs, web = own_stack  # not the shared stack: the replacement worker starts cold
    rs.wait_ready()
    out = {}

    def slow():
        out["r"] = _get(web, "/api/v1/render", params={"volume": "mri_head", **SLOW})

    t = threading.Thread(target=slow)
    t.start()
    deadline = time.monotonic() + 60
    victim = None
    while victim is None and time.monotonic() < deadline:
        victim = next((w["pid"] for w in rs.status()["workers"] if w["state"] == "busy"), None)
        time.sleep(0.02)
    assert victim
    os.kill(victim, signal.SIGKILL)
    t.join()
    assert out["r"].status_code == 200  # retried once on the other worker
    assert str(victim) not in out["r"].headers["X-Worker-Pids"]
    rs.wait_ready(exclude_pids={victim})
    r = _get(web, "/api/v1/render", params={"volume": "mri_head", "rz": 45})
    assert r.status_code == 200 and Image.open(io.BytesIO(r.content)).format == "PNG"
    assert victim not in {w["pid"] for w in rs.status()["workers"]}


def test_http_client_gone_drops_the_queued_render(stack):
    rs, web = stack
    rs.wait_ready()
    before = rs.status()["stats"].get("dropped", 0)
    threads = [threading.Thread(target=_get, args=(web, "/api/v1/render"), kwargs={"params": {"volume": "mri_head", **SLOW}})
               for _ in range(2)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 60
    while sum(w["state"] == "busy" for w in rs.status()["workers"]) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    with pytest.raises(httpx.ReadTimeout):  # this client gives up while its request waits
        _get(web, "/api/v1/render", params={"volume": "mri_head", "rx": 5}, timeout=0.5)
    deadline = time.monotonic() + 30
    while rs.status()["stats"].get("dropped", 0) == before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert rs.status()["stats"].get("dropped", 0) == before + 1
    for t in threads:
        t.join()


def test_busy_render_server_gives_503_with_retry_after(small_stack):
    rs, web = small_stack

    async def go():
        async with httpx.AsyncClient(base_url=web.url, timeout=300) as c:
            return await asyncio.gather(*[c.get("/api/v1/render", params={"volume": "mri_head", **SLOW, "ry": i}) for i in range(3)])

    rs_ = asyncio.run(go())
    codes = sorted(r.status_code for r in rs_)
    assert codes[0] == 200 and 503 in codes, codes
    busy = next(r for r in rs_ if r.status_code == 503)
    assert int(busy.headers["Retry-After"]) >= 1 and "busy" in busy.json()["detail"]


def test_render_server_gone_gives_503_with_a_message(small_stack):
    rs, web = small_stack
    assert _get(web, "/api/v1/render", params={"volume": "ball32"}).status_code == 200
    workers = [w["pid"] for w in rs.status()["workers"]]
    rs.proc.send_signal(signal.SIGKILL)  # no clean-up: the socket file stays (connection refused)
    rs.proc.wait()
    for r in (_get(web, "/api/v1/render", params={"volume": "ball32"}),
              httpx.post(web.url + "/api/v1/render", json={"volume": "ball32"}, timeout=30),
              _get(web, "/api/v1/volumes")):
        assert r.status_code == 503
        assert "render server" in r.json()["detail"] and "not reachable" in r.json()["detail"]
        assert "Traceback" not in r.text and r.headers["Retry-After"]
    h = _get(web, "/health/render")
    assert h.status_code == 503 and h.json()["status"] == "unreachable"
    assert _get(web, "/health").status_code == 200
    page = _get(web, "/")
    assert page.status_code == 200 and "not reachable" in page.text
    deadline = time.monotonic() + 30  # orphaned workers see EOF on their channel and exit
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in workers)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
