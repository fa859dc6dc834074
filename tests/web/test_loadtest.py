"""`permweb loadtest` against the real stack: bounded, seeded, only 200 or fast 503, the
table and the JSON figures; it refuses remote targets and bad mixes before sending."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys

import pytest

from web.loadtest import MixError, draw, is_loopback, load_mix


def permweb(*args, timeout=600):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    return subprocess.run([sys.executable, "-m", "web.cli", *args], capture_output=True, text=True, timeout=timeout, env=env)


SMALL_MIX = """
method: {GET: 1, POST: 1}
volume: {ball32: 3, mri_head: 1}
rx: {uniform: [-180, 180]}
ry: {uniform: [-90, 90]}
mode: {composite: 2, mip: 1}
shading: {true: 1, false: 1}
size: {32: 1, 64: 1}
format: {png: 2, gif: 1}
"""


def test_loadtest_runs_bounded_and_reports(stack, tmp_path):
    rs, web = stack
    mix = tmp_path / "mix.yaml"
    mix.write_text(SMALL_MIX)
    out = tmp_path / "out.json"
    r = permweb("loadtest", "--url", web.url, "--concurrency", "6", "--requests", "30", "--mix", str(mix), "--seed", "7",
                "--json", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s["requests"] == 30 and set(s["status"]) <= {"200", "503"} and s["status"].get("200", 0) > 0
    assert s["errors"] == {} and s["503_without_retry_after"] == 0
    assert s["latency_ms"]["n"] == 30 and s["latency_ms"]["p50"] <= s["latency_ms"]["p99"] <= s["latency_ms"]["max"]
    assert s["server_render_ms"]["n"] == s["status"]["200"] and s["bytes"] > 0
    for key in ("client latency", "server X-Render-Ms", "server X-Queue-Ms", "throughput"):
        assert key in r.stdout
    r = permweb("loadtest", "--url", web.url, "--concurrency", "2", "--duration", "1", "--mix", str(mix), "--no-progress")
    assert r.returncode == 0 and "requests in" in r.stdout  # by time: stops by itself


def test_same_seed_same_requests_and_default_mix_is_valid():
    mix = load_mix()
    a = [draw(mix, random.Random(3)) for _ in range(5)]
    assert a == [draw(mix, random.Random(3)) for _ in range(5)]
    from web.models import RenderRequest

    for _, fields in (draw(mix, random.Random(i)) for i in range(50)):
        RenderRequest(**fields)  # every drawn request is a valid one


def test_refuses_remote_targets_and_bad_mixes(tmp_path):
    assert is_loopback("http://127.0.0.1:8000") and is_loopback("http://localhost:1") and not is_loopback("http://10.1.2.3")
    r = permweb("loadtest", "--url", "http://10.1.2.3:8000", "--requests", "1")
    assert r.returncode == 2 and "--allow-remote" in r.stderr
    bad = tmp_path / "bad.yaml"
    for text, msg in (("rotx: {uniform: [0, 1]}", "not a render field"), ("rx: {uniform: [5, 1]}", "low <= high"),
                      ("mode: {mip: 0}", "weight must be a number > 0"), ("method: {PUT: 1}", "GET and/or POST")):
        bad.write_text(text)
        with pytest.raises(MixError, match=msg):
            load_mix(bad)
    r = permweb("loadtest", "--requests", "1", "--mix", str(bad))
    assert r.returncode == 2 and "GET and/or POST" in r.stderr and "Traceback" not in r.stderr
