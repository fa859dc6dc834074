"""Renderer core benchmark: per-stage ms and Mvoxels/s, numba kernels vs the numpy twin.

    python bench/bench_core.py [--sizes 64 128 256] [--frames 5]

Each configuration: one warm-up frame (JIT, caches), then the median of ``--frames``
frames.  The baseline is the plain-numpy twin of the same kernels (``backend="numpy"``),
timed in the same run on the same volume, so the ratio survives a noisy machine.
Volume: the 3-D Shepp-Logan phantom, "grey" transfer function (opacity ramp from the 75th
to the 99th percentile), view (30, 20, 10) degrees.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import describe  # noqa: E402
from renderer.params import RenderParams  # noqa: E402
from renderer.phantoms import shepp_logan  # noqa: E402
from renderer.pipeline import render  # noqa: E402
from renderer.volume import Volume  # noqa: E402

STAGES = ("setup", "gradient", "classify", "shade", "warp_composite", "finish")


def timed(vol, p, frames, backend="numba"):
    render(vol, p, backend=backend)  # warm-up: JIT and per-volume caches
    runs = []
    for _ in range(frames):
        t = time.perf_counter()
        res = render(vol, p, backend=backend)
        runs.append(((time.perf_counter() - t) * 1e3, {s.name: s.ms for s in res.stages}, res))
    runs.sort(key=lambda r: r[0])
    return runs[len(runs) // 2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--numpy-frames", type=int, default=1)
    ns = ap.parse_args(argv)
    print(f"# machine: {describe()}")
    print("# Shepp-Logan, tf grey, view (30, 20, 10); median of", ns.frames, "frames after warm-up")
    head = f"{'size':>5} {'filter':>9} {'cls':>4} {'shade':>5} " + " ".join(f"{s[:8]:>8}" for s in STAGES)
    print(head + f" {'total':>8} {'Mvox/s':>7} {'numpy ms':>9} {'speedup':>8}")
    for n in ns.sizes:
        vol = Volume(shepp_logan(n), name=f"shepp_logan{n}")
        for filt in ("zoh", "trilinear"):
            for cls in ("pre", "post"):
                for shading in (False, True):
                    p = RenderParams(30, 20, 10, filter=filt, classification=cls, shading=shading, tf="grey")
                    total, st, res = timed(vol, p, ns.frames)
                    ref_total, _, ref = timed(vol, p, ns.numpy_frames, backend="numpy")
                    mvox = n**3 / (st["warp_composite"] / 1e3) / 1e6
                    cells = " ".join(f"{st[s]:8.1f}" for s in STAGES)
                    print(f"{n:5d} {filt:>9} {cls:>4} {str(shading):>5} {cells} {total:8.1f} {mvox:7.1f} {ref_total:9.0f} {ref_total / total:7.1f}x",
                          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
