"""Service figures from `permweb loadtest` (docs/performance.md, "Load test").

Starts `permweb serve` (W workers, default queue) on a free port, runs the loadtest script
at concurrency 1, W and 4W and a soak, and prints a markdown table; beside concurrency 1 the
in-process render time of the same seeded frames (renderer.render + encode, this process:
the service overhead is the difference).  Memory of the render-server tree (PSS) before and
after the soak, then after shutdown: shared-memory blocks and descriptors left.

  .venv/bin/python bench/bench_loadtest.py [--workers 2] [--requests 40] [--soak 300]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def loadtest(url: str, c: int, out: Path, *, requests: int | None = None, duration: float | None = None, seed: int = 1) -> dict:
    cmd = [sys.executable, "-m", "web.cli", "loadtest", "--url", url, "--concurrency", str(c), "--seed", str(seed),
           "--json", str(out), "--no-progress"]
    cmd += ["--requests", str(requests)] if requests else ["--duration", str(duration)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def in_process_ms(n: int, seed: int) -> float:
    """Median wall time of renderer.render + encode for the loadtest's first n seeded requests."""
    from renderer.image import encode
    from renderer.pipeline import render
    from server.volumes import load_volume
    from web.loadtest import draw, load_mix
    from web.models import RenderRequest

    mix, rng, vol = load_mix(), random.Random(seed), load_volume("mri_head")
    reqs = [RenderRequest(**draw(mix, rng)[1]) for _ in range(n)]
    render(vol, reqs[0].to_render_params())  # JIT / caches warm, as in a warmed worker
    ts = []
    for q in reqs:
        t0 = time.perf_counter()
        res = render(vol, q.to_render_params())
        encode(res.image, q.format, q.size, grey=res.grey)
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))


def status(sock: str) -> dict:
    r = subprocess.run([sys.executable, "-m", "web.cli", "status", "--socket", sock, "--memory", "--json"],
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--requests", type=int, default=40)
    ap.add_argument("--soak", type=float, default=300.0)
    ns = ap.parse_args()
    w = ns.workers
    tmp = Path(tempfile.mkdtemp(prefix="permweb-loadtest-"))
    sock = str(tmp / "render.sock")
    from server.testing import free_port, wait_until

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    env["PERMWEB_DATA_ROOT"] = str(tmp / "data")
    serve = subprocess.Popen([sys.executable, "-m", "web.cli", "serve", "--socket", sock, "--port", str(port), "--workers",
                              str(w), "--log-level", "warning"], stdout=subprocess.DEVNULL, stderr=open(tmp / "serve.log", "wb"),
                             env=env)
    import httpx

    def ready():
        try:
            return httpx.get(url + "/health/render", timeout=5).json().get("ready") == w
        except (httpx.HTTPError, ValueError):
            return False

    wait_until(ready, 900, "permweb serve", interval=0.5)
    rows = []
    for c in (1, w, 4 * w):
        s = loadtest(url, c, tmp / f"c{c}.json", requests=ns.requests * max(1, c // 2))
        rows.append((f"{c}", s))
    before = status(sock)
    fds = lambda: (len(os.listdir(f"/proc/{before['pid']}/fd")), len(os.listdir(f"/proc/{serve.pid}/fd")))  # noqa: E731
    fds0 = fds()
    soak = loadtest(url, 2 * w, tmp / "soak.json", duration=ns.soak, seed=2)
    after = status(sock)
    rows.append((f"{2 * w} (soak {ns.soak:g} s)", soak))
    rs_pid = before["pid"]
    fds1 = fds()
    serve.send_signal(signal.SIGTERM)
    code = serve.wait(60)
    time.sleep(1)
    left = [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{rs_pid}-")]
    inproc = in_process_ms(ns.requests, 1)

    print(f"W = {w} workers, default mix (web/loadtest_mix.yaml), {os.cpu_count()} CPUs\n")
    print("| concurrency | requests | req/s | 200/s | 200 | 503 | errors | p50 ms | p95 ms | p99 ms | max ms | 503 p50 / max ms | X-Render-Ms p50 | X-Queue-Ms p50 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, s in rows:
        lat, b = s["latency_ms"], s["latency_ms_by_status"].get("503", {})
        print(f"| {label} | {s['requests']} | {s['throughput_rps']:.2f} | {s['ok_rps']:.2f} | {s['status'].get('200', 0)} | "
              f"{s['status'].get('503', 0)} | {sum(s['errors'].values())} | {lat['p50']:.0f} | {lat['p95']:.0f} | "
              f"{lat['p99']:.0f} | {lat['max']:.0f} | {b.get('p50', 0):.1f} / {b.get('max', 0):.1f} | "
              f"{s['server_render_ms'].get('p50', 0):.0f} | {s['server_queue_ms'].get('p50', 0):.0f} |")
    others = sorted({k for _, s in rows for k in s["status"]} - {"200", "503"})
    print(f"\nstatus codes other than 200/503: {others or 'none'}")
    print(f"concurrency 1: client p50 {rows[0][1]['latency_ms']['p50']:.0f} ms vs in-process render+encode of the same "
          f"frames p50 {inproc:.0f} ms: service overhead {rows[0][1]['latency_ms']['p50'] - inproc:.0f} ms")
    pss0, pss1 = before["memory"]["total_pss"] / 2**20, after["memory"]["total_pss"] / 2**20
    print(f"soak: render-server tree PSS {pss0:.1f} MiB before, {pss1:.1f} MiB after ({pss1 - pss0:+.1f} MiB); "
          f"open fds (render server, web tier) {fds0} before, {fds1} after; after SIGTERM: exit {code}, {len(left)} shm blocks left, "
          f"worker restarts {after['stats'].get('crashed', 0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
