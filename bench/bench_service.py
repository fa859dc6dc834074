"""Service-level figures of issue 9: overhead beside the render, memory per worker, a big CT.

    python bench/bench_service.py [--overhead-frames 20] [--big-slices 1000] [--skip-big]

1. Overhead: the built-in head, shaded, 256^2 PNG, through ``GET /api/v1/render`` of a
   real stack (render server + uvicorn, 2 workers): per request the HTTP wall time
   (client side), ``X-Render-Ms`` (the renderer's stages) and ``X-Encode-Ms``; medians.
2. Memory per worker: the synthetic 512 x 512 x 250 CT of the peer benchmark
   (bench/peers/scenes.py) served with 2 workers, after unshaded and shaded frames: each
   worker's RSS, PSS and the part of it that is the shared volume (smaps), from the render
   server's own STATUS (server/memstat.py).
3. Scale: a 512 x 512 x ``--big-slices`` uint16 CT (the synthetic torso stacked along z),
   loaded from .npy with the default voxel limit, 2 workers: first and steady ms per frame,
   unshaded and shaded, and the memory as in 2.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import code_version, describe, describe_load  # noqa: E402
from bench.peers.scenes import synthetic_ct  # noqa: E402
from server.protocol import MsgType  # noqa: E402
from server.testing import running_stack, start_render_server  # noqa: E402

RAMP = [[0, 0, 0, 0, 0], [12.75, 0.05, 0.05, 0.05, 0.0], [255, 1, 1, 1, 0.2]]


def overhead(tmp: Path, frames: int) -> None:
    """wall - X-Render-Ms per request through three HTTP clients, alternated frame by frame
    on one stack: httpx (a Python client, the figure the earlier rounds reported), the
    standard library's http.client (a leaner Python client: the difference is the clients'
    own time) and curl (a native client, as an operator would time it: ``%{time_total}`` of
    the second of two requests on one kept-alive connection, when ``curl`` is installed),
    and the ``GET /health`` floor of the first two.
    The reply headers split the rest: encode (in the worker), the render server (wall
    inside it besides render and encode), and the web tier + client (wall - X-Server-Ms)."""
    import http.client
    import shutil
    import subprocess
    from urllib.parse import urlencode

    import httpx

    curl = shutil.which("curl")
    fmt = "%{time_total} %header{x-render-ms} %header{x-encode-ms} %header{x-server-ms}\\n"

    print("\n## Service overhead: head, shaded, 256^2 PNG, 2 workers")
    with running_stack(tmp / "overhead", ["mri_head"], workers=2) as (rs, web):
        url = f"{web.url}/api/v1/render"
        q = {"volume": "mri_head", "rx": 90, "tf": "mri_head", "shading": "true", "size": 256, "format": "png"}
        clients = ("httpx", "http.client", "curl") if curl else ("httpx", "http.client")
        rows = {name: [] for name in clients}
        health = {"httpx": [], "http.client": []}
        conn = http.client.HTTPConnection("127.0.0.1", web.port, timeout=60)

        def stdlib_get(path: str):
            conn.request("GET", path)
            r = conn.getresponse()
            body = r.read()
            if r.status != 200:
                raise RuntimeError(f"{path}: HTTP {r.status} {body[:200]!r}")
            return r.headers

        with httpx.Client(timeout=60) as c:
            for i in range(frames + 3):
                q["rz"] = float(i)  # a new view each time: nothing cached but the volume's PPS
                for name in (clients if i % 2 == 0 else clients[::-1]):
                    if name == "curl":  # a warm-up request, then the timed one on the same connection
                        q2 = {**q, "rz": q["rz"] + 0.5}
                        out = subprocess.run([curl, "-s", "-o", "/dev/null", "-o", "/dev/null", "-w", fmt,
                                              f"{url}?{urlencode(q2)}", f"{url}?{urlencode(q)}"],
                                             capture_output=True, text=True, check=True).stdout.split("\n")[1].split()
                        if i >= 3:
                            wall, render, enc, srv = (float(x) for x in out)
                            rows[name].append((wall * 1e3, render, enc, srv))
                        continue
                    t0 = time.perf_counter()
                    if name == "httpx":
                        r = c.get(url, params=q)
                        r.raise_for_status()
                        h = r.headers
                    else:
                        h = stdlib_get("/api/v1/render?" + urlencode(q))
                    wall = (time.perf_counter() - t0) * 1e3
                    t0 = time.perf_counter()
                    if name == "httpx":
                        c.get(f"{web.url}/health").raise_for_status()
                    else:
                        stdlib_get("/health")
                    hl = (time.perf_counter() - t0) * 1e3
                    if i >= 3:
                        rows[name].append((wall, float(h["X-Render-Ms"]), float(h.get("X-Encode-Ms", 0)),
                                           float(h["X-Server-Ms"])))
                        health[name].append(hl)
        conn.close()
        print("| client | frames | HTTP wall ms | X-Render-Ms | X-Encode-Ms | render server besides render + encode ms "
              "| web tier + client ms | **wall - render ms** | GET /health ms |\n|---|---|---|---|---|---|---|---|---|")
        for name, rs_ in rows.items():
            med = lambda f: statistics.median(f(x) for x in rs_)  # noqa: E731
            floor = f"{statistics.median(health[name]):.2f}" if health.get(name) else "-"
            print(f"| {name} | {len(rs_)} | {med(lambda x: x[0]):.1f} | {med(lambda x: x[1]):.1f} | {med(lambda x: x[2]):.1f} "
                  f"| {med(lambda x: x[3] - x[1] - x[2]):.2f} | {med(lambda x: x[0] - x[3]):.2f} "
                  f"| **{med(lambda x: x[0] - x[1]):.2f}** | {floor} |")


def _memory_rows(rs, label: str) -> None:
    st = rs.status(memory=True)
    mem = st.get("memory") or {}
    procs = mem.get("processes", {})
    for name, p in sorted(procs.items()):
        if not name.startswith("worker"):
            continue
        rss, pss, shm = p.get("rss", 0), p.get("pss", 0), p.get("shm_rss", 0)
        print(f"| {label} | {name} | {rss / 2**20:.0f} | {pss / 2**20:.0f} | {shm / 2**20:.0f} | {(rss - shm) / 2**20:.0f} |")


def ct_memory(tmp: Path, ct: np.ndarray, name: str, frames: int = 3) -> None:
    path = tmp / f"{name}.npy"
    np.save(path, ct)
    print(f"\n## {name}: {ct.shape[2]} x {ct.shape[1]} x {ct.shape[0]} {ct.dtype} ({ct.nbytes / 2**20:.0f} MiB), 2 workers")
    rs = start_render_server(tmp / name, [str(path)], workers=2, queue_length=8)
    try:
        vol = next(v for v in rs.status()["volumes"] if v != "mri_head")
        print("| frame | first ms (X-Render-Ms) | steady ms (median of 3) | stages of the first (ms) |\n|---|---|---|---|")
        kinds = (("unshaded", {"tf": RAMP, "ert": 0.95}),
                 ("shaded", {"tf": RAMP, "ert": 0.95, "shading": True}),
                 ("shaded post", {"tf": RAMP, "ert": 0.95, "shading": True, "classification": "post"}),
                 ("MIP", {"mode": "mip"}))
        for label, params in kinds:
            ms = []
            for i in range(frames + 1):
                m = rs.render(vol, {"rx": 30.0 + i, "ry": 20.0, "rz": 10.0, **params}, "png", 512)
                if m.type != MsgType.IMAGE:
                    raise RuntimeError(m.header)
                ms.append((m.header["render_ms"], ", ".join(f"{st['name']}={st['status']} {st.get('ms', 0):.0f} ms"
                                                            for st in m.header.get("stages", []))))
            print(f"| {label} | {ms[0][0]:.0f} | {statistics.median(x[0] for x in ms[1:]):.0f} | {ms[0][1]} |")
        print("\n| after | process | RSS MiB | PSS MiB | of it shared memory (the volume, its derived blocks) MiB | private + caches MiB |\n|---|---|---|---|---|---|")
        _memory_rows(rs, "the frames above, one after another")
        # then both workers at once, each a shaded pre- and a post-classified frame: the second
        # worker maps the gradients' blocks the first one built (server.derived)
        for label, params in kinds[1:3]:
            ts = [threading.Thread(target=rs.render, args=(vol, {"rx": 50.0 + i, "ry": 20.0, **params}, "png", 512))
                  for i in range(2)]
            for t in ts:
                t.start()
            for t in ts:
                t.join()
        _memory_rows(rs, "then two shaded pre and two post frames at once")
    finally:
        rs.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--overhead-frames", type=int, default=20)
    ap.add_argument("--big-slices", type=int, default=1000)
    ap.add_argument("--skip-big", action="store_true")
    ns = ap.parse_args(argv)
    print(f"# machine: {describe()}\n# code: {code_version()}\n# {describe_load()}")
    with tempfile.TemporaryDirectory(prefix="permweb-bench-service-") as t:
        tmp = Path(t)
        overhead(tmp, ns.overhead_frames)
        ct = synthetic_ct()
        ct_memory(tmp, ct, "ct512x512x250")
        if not ns.skip_big:
            reps = -(-ns.big_slices // ct.shape[0])
            big = np.concatenate([ct] * reps, axis=0)[: ns.big_slices].astype(np.uint16) * 16
            del ct
            ct_memory(tmp, big, f"ct512x512x{ns.big_slices}")
    print(f"\n# {describe_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
