"""Overload and observability through the real stack (issue 10): 100 concurrent renders
against 2 workers get only 200 or a fast 503 + Retry-After (defect 4: the 503s must not
wait behind the renders); every answer carries an X-Request-Id; /metrics exposes the
request, queue, worker, stage and volume figures."""

from __future__ import annotations

import asyncio
import json
import re
import time

import httpx
import numpy as np
import pytest

from server.testing import running_stack

#: Issue 10, defect 4: "admission must answer 503 + Retry-After in < 50 ms at that load",
#: asserted on the web tier's own time for each 503 (its access-log ``ms``: from the
#: request reaching the app to the answer).  What the client sees also holds the client's
#: and uvicorn's HTTP work for 100 simultaneous connections on a loaded 2-core machine: that
#: is reported, and asserted only as an ordering (a 503 never waits for a render).
BUSY_MS = 50.0


@pytest.fixture(scope="module")
def busy_stack(tmp_path_factory, phantom_path):
    with running_stack(tmp_path_factory.mktemp("overload"), ["mri_head", phantom_path], workers=2, queue_length=16) as s:
        yield s


async def _burst(url: str, n: int, params: dict) -> list[tuple[int, float, httpx.Headers]]:
    async with httpx.AsyncClient(timeout=300, limits=httpx.Limits(max_connections=n)) as c:
        async def one(i):
            t0 = time.perf_counter()
            r = await c.get(url + "/api/v1/render", params={**params, "ry": float(i)})
            return r.status_code, (time.perf_counter() - t0) * 1e3, r.headers
        return await asyncio.gather(*(one(i) for i in range(n)))


def test_100_concurrent_renders_get_200_or_a_fast_503(busy_stack, capsys):
    rs, web = busy_stack
    rs.wait_ready()
    httpx.get(web.url + "/api/v1/render", params={"volume": "mri_head", "size": 64}, timeout=120)  # warm the web tier
    out = asyncio.run(_burst(web.url, 100, {"volume": "mri_head", "shading": True, "tf": "mri_head", "size": 256}))
    ok = [ms for st, ms, _ in out if st == 200]
    busy = [ms for st, ms, _ in out if st == 503]
    assert len(ok) + len(busy) == 100 and ok and busy, sorted({st for st, _, _ in out})
    assert all(int(h["retry-after"]) >= 1 for st, _, h in out if st == 503)
    p50, p99 = np.percentile(busy, [50, 99])
    with capsys.disabled():
        print(f"\n  100 concurrent: {len(ok)} x 200 (min {min(ok):.0f} ms), {len(busy)} x 503: p50 {p50:.1f} ms, "
              f"p99 {p99:.1f} ms, max {max(busy):.1f} ms")
    lines = [json.loads(x) for x in web.log_path.read_text().splitlines() if x.startswith("{")]
    server = [x["ms"] for x in lines[-100:] if x["route"] == "/api/v1/render" and x["status"] == 503]
    assert len(server) == len(busy)
    with capsys.disabled():
        print(f"  web tier's own time per 503: p50 {np.percentile(server, 50):.2f} ms, max {max(server):.2f} ms")
    assert max(server) < BUSY_MS
    assert np.percentile(busy, 90) < min(ok)  # a 503 does not wait for a render
    assert rs.status()["stats"].get("crashed", 0) == 0


def test_request_id_and_metrics(busy_stack):
    rs, web = busy_stack
    r = httpx.get(web.url + "/api/v1/render", params={"volume": "ball32", "size": 32}, headers={"X-Request-Id": "abc-123"},
                  timeout=120)
    assert r.status_code == 200 and r.headers["x-request-id"] == "abc-123"
    r = httpx.get(web.url + "/api/v1/render", params={"volume": "nope"}, headers={"X-Request-Id": "../bad id"}, timeout=60)
    assert r.status_code == 404 and re.fullmatch(r"[0-9a-f]{32}", r.headers["x-request-id"])  # not echoed: a new id
    # a control character is not HTTP at all: uvicorn's parser (httptools) refuses the request
    r = httpx.get(web.url + "/api/v1/render", params={"volume": "nope"}, headers={"X-Request-Id": "bad\x7f"}, timeout=60)
    assert r.status_code == 400 and "bad" not in r.headers.get("x-request-id", "")
    assert httpx.get(web.url + "/health", timeout=10).headers["x-request-id"]
    m = httpx.get(web.url + "/metrics", timeout=30)
    assert m.status_code == 200 and m.headers["content-type"].startswith("text/plain")
    text = m.text
    assert re.search(r'permweb_http_requests_total\{method="GET",route="/api/v1/render",status="200"\} [1-9]', text)
    assert 'permweb_http_requests_total{method="GET",route="/api/v1/render",status="404"}' in text
    assert 'permweb_http_request_duration_seconds_bucket{le="0.05",method="GET",route="/api/v1/render",status="200"}' in text
    assert re.search(r'permweb_render_stage_ms_count\{stage="warp_composite"\} [1-9]', text)
    st = rs.status()
    assert float(re.search(r"^permweb_volume_bytes (\S+)$", text, re.M).group(1)) == st["volume_bytes"]
    for g in ("permweb_queue_depth", "permweb_busy_workers", "permweb_worker_restarts", "permweb_render_server_up 1.0"):
        assert g in text
    log = web.log_path.read_text()
    assert '"id": "abc-123"' in log and '"volume": "ball32"' in log and '"params_hash"' in log and '"render_ms"' in log
