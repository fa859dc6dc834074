"""Ablation of the speed work: the same frames rendered by several commits of renderer/, in one run.

    python bench/bench_ablation.py [--revs ba37e6c ad36e27 HEAD] [--rounds 5] [--threads 2 1]
                                   [--scenes pre post ...] [--size 256]

Each revision's ``renderer/`` is exported with ``git archive`` into a temporary folder (its
own numba cache), and every (revision, scene, threads) cell runs in a fresh process that
warms up once and then times ``--frames`` frames; the cells are interleaved round by round
(A, B, C, A, B, C, ...) so a noisy shared machine hits every revision alike, and the table
shows medians over all rounds.  Effective cores (bench.machine) are measured before and
after.  Knobs that are parameters (octree off, exact normals) are rows of their own, so
their part of the change is visible too.

Scenes: the 256^3 Shepp-Logan phantom as uint8, the issue's ramp TF (grey v/255, opacity
0 at 12.75 to 0.2 at 255), trilinear, early ray termination 0.95, Phong ka 0.3 kd 0.6 ks 0.3
power 20, view (30, 20, 10); MIP; the built-in head at its 256^2 output, mri_head preset,
shaded; and a dense TF (every voxel opacity 0.05, no early termination).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import code_version, describe, describe_load  # noqa: E402

SCENES = {
    "pre": dict(classification="pre"),
    "post": dict(classification="post"),
    "pre_shaded": dict(classification="pre", shading=True),
    "post_shaded": dict(classification="post", shading=True),
    "pre_shaded_exact": dict(classification="pre", shading=True, normals="exact"),
    "post_shaded_exact": dict(classification="post", shading=True, normals="exact"),
    "pre_octree_off": dict(classification="pre", octree="off"),
    "mip": dict(mode="mip"),
    "dense": dict(classification="post", tf="dense", ert=1.0),
    "head_shaded": dict(volume="head", classification="pre", shading=True),
}

#: One cell, run in a child process with ``sys.path[0]`` = the revision's tree.
CELL = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numba, numpy as np
from renderer import RenderParams, Volume, render
# after the import: renderer._kernels picks numba's threading layer (workqueue, as in the
# service); setting the thread count first would start numba's default layer (OpenMP)
numba.set_num_threads(int(sys.argv[3]))
from renderer.phantoms import shepp_logan
from renderer.transfer import TransferFunction
spec = json.loads(sys.argv[2])
size, frames = int(sys.argv[4]), int(sys.argv[5])
if spec.pop("volume", None) == "head":
    sys.path.insert(1, sys.argv[6])
    from server.volumes import builtin_head
    vol, tf, ang = builtin_head(), "mri_head", (90.0, 0.0, 0.0)
else:
    vol = Volume((shepp_logan(size) * 255).astype(np.uint8), name="sl")
    tf = TransferFunction(((0, 0, 0, 0, 0), (12.75, 0.05, 0.05, 0.05, 0.0), (255, 1, 1, 1, 0.2)), name="ramp")
    ang = (30.0, 20.0, 10.0)
if spec.get("tf") == "dense":
    spec["tf"] = TransferFunction(((0, 0.5, 0.5, 0.5, 0.05), (255, 1, 1, 1, 0.05)), name="dense")
kw = dict(tf=tf, ert=0.95, filter="trilinear", ka=0.3, kd=0.6, ks=0.3, shininess=20.0)
if "fit" in getattr(RenderParams, "__dataclass_fields__", {}):
    kw["fit"] = "sphere"  # the screen box of every revision before issue 12, so all compare alike
kw.update(spec)
try:
    p = RenderParams(*ang, **kw)
except TypeError as e:  # a knob this revision does not have
    print(json.dumps({"skip": str(e)})); sys.exit(0)
render(vol, p)
out = []
for _ in range(frames):
    t0 = time.perf_counter(); r = render(vol, p)
    out.append([(time.perf_counter() - t0) * 1e3, r.stage("warp_composite").ms, r.samples])
print(json.dumps({"runs": out}))
"""


def export(rev: str, dest: Path) -> Path:
    """renderer/ (and server/ for the head) of ``rev`` under ``dest/rev``."""
    d = dest / rev.replace("/", "_")
    d.mkdir(parents=True, exist_ok=True)
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "renderer", "server"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(d)], input=tar, check=True)
    return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--revs", nargs="+", default=["ba37e6c", "HEAD"])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--threads", nargs="+", type=int, default=[2, 1])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json", type=Path)
    ns = ap.parse_args(argv)
    print(f"# machine: {describe()}")
    print(f"# code: {code_version()}; before: {describe_load()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="permweb-ablation-") as tmp:
        trees = {rev: export(rev, Path(tmp)) for rev in ns.revs}
        cells: dict = {}
        for rnd in range(ns.rounds):
            for scene in ns.scenes:
                for th in ns.threads:
                    for rev, tree in trees.items():
                        o = subprocess.run([sys.executable, "-c", CELL, str(tree), json.dumps(SCENES[scene]), str(th),
                                            str(ns.size), str(ns.frames), str(tree)], capture_output=True, text=True)
                        if o.returncode:
                            print(o.stderr[-3000:], file=sys.stderr)
                            return 1
                        res = json.loads(o.stdout.strip().splitlines()[-1])
                        cells.setdefault((scene, th, rev), []).extend(res.get("runs", []))
            print(f"# round {rnd + 1}/{ns.rounds} done; {describe_load()}", flush=True)
    print(f"# after: {describe_load()}")
    base = ns.revs[0]
    head = f"| scene | threads | " + " | ".join(f"{r} total ms | {r} warp ms" for r in ns.revs) + f" | warp ratio vs {base} |"
    print(head)
    print("|" + "---|" * (2 + 2 * len(ns.revs) + 1))
    rows = []
    for scene in ns.scenes:
        for th in ns.threads:
            cols, warps = [], {}
            for rev in ns.revs:
                runs = cells.get((scene, th, rev), [])
                if not runs:
                    cols += ["-", "-"]
                    continue
                tot = statistics.median(r[0] for r in runs)
                warp = statistics.median(r[1] for r in runs)
                warps[rev] = warp
                cols += [f"{tot:.1f}", f"{warp:.1f}"]
            ratio = " / ".join(f"{warps[r] / warps[base]:.2f}" for r in ns.revs[1:] if r in warps and base in warps)
            print(f"| {scene} | {th} | " + " | ".join(cols) + f" | {ratio or '-'} |")
            rows.append({"scene": scene, "threads": th, "cells": {r: cells.get((scene, th, r), []) for r in ns.revs}})
    if ns.json:
        ns.json.write_text(json.dumps({"machine": describe(), "revs": ns.revs, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
