"""Cold start per variant: the first `permweb render` of each kernel path the render
workers warm up (server.worker.warmup_scenes()), with numba's cache empty.

    .venv/bin/python bench/bench_coldstart.py [--volume mri_head] [--alone]

Each variant runs in a fresh process (`permweb render ... -o tmp.png`) against one
NUMBA_CACHE_DIR that starts empty: the column "after the previous" is what a user meets
going down the form (kernels compiled by an earlier variant are loaded from the cache);
``--alone`` also runs every variant from an empty cache of its own.  Printed: wall and CPU
(user + sys) seconds of the process, a markdown table for docs/performance.md.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import code_version, describe, describe_load  # noqa: E402


def variants() -> list[tuple[str, list[str]]]:
    from server.worker import warmup_scenes

    out = []
    for scene in warmup_scenes():
        mode, cls, shading = scene["mode"], scene["classification"], scene["shading"]
        extra = {k: v for k, v in scene.items() if k not in ("mode", "classification", "shading")}
        args = ["--mode", mode, "--classification", cls, "--shading" if shading else "--no-shading"]
        for k, v in extra.items():
            args += [f"--{k}", str(v)]
        label = f"{mode} {cls}{' shaded' if shading else ''}" + "".join(f" {k}={v}" for k, v in extra.items())
        out.append((label, args))
    return out


def run(args: list[str], volume: str, cache: str) -> tuple[float, float]:
    """(wall s, CPU s) of one `permweb render` process with NUMBA_CACHE_DIR=cache."""
    with tempfile.TemporaryDirectory() as d:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "web.cli", "render", "--volume", volume, *args, "-o", f"{d}/f.png"],
                       check=True, stdout=subprocess.DEVNULL, env={**os.environ, "NUMBA_CACHE_DIR": cache}, cwd=ROOT)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--volume", default="mri_head")
    ap.add_argument("--alone", action="store_true", help="also run each variant from an empty cache of its own")
    ns = ap.parse_args()
    print(f"{describe()}\n{code_version()}; {describe_load()}\n")
    rows = []
    with tempfile.TemporaryDirectory() as shared:
        for label, args in variants():
            seq = run(args, ns.volume, shared)
            alone = None
            if ns.alone:
                with tempfile.TemporaryDirectory() as own:
                    alone = run(args, ns.volume, own)
            rows.append((label, seq, alone))
            print(f"  {label}: after the previous {seq[0]:.1f} s wall / {seq[1]:.1f} s CPU"
                  + (f"; alone {alone[0]:.1f} s / {alone[1]:.1f} s" if alone else ""), flush=True)
    print(f"\n{describe_load()}\n")
    head = "| variant | after the previous: wall s | CPU s |" + (" alone: wall s | CPU s |" if ns.alone else "")
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for label, seq, alone in rows:
        print(f"| {label} | {seq[0]:.1f} | {seq[1]:.1f} |" + (f" {alone[0]:.1f} | {alone[1]:.1f} |" if alone else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
