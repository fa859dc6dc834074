"""Fill numba's on-disk cache before the suite, in two processes at once.

Most of a cold suite's time is numba compiling the warp kernel once per argument type
(data dtype, contiguous or brick-view layout, exact or quantised normals), and the suite
meets those types one after another in one process.  LLVM compiles on one core, so `make test` first runs this in two processes side by side, each compiling
half of the types the tests and the render workers use; the tests then load them from the
cache.  It only renders tiny volumes; a type it misses is compiled by the test that needs
it, as before, so the suite's results never depend on it.

    python -m tests.prewarm          # both halves, in parallel (what make test runs)
    python -m tests.prewarm K 2      # half K only
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np


def _in_process(dtype: str) -> None:
    """In-process volumes of ``dtype``, whole and bricked (the renderer tests' types)."""
    from renderer import bricks
    from renderer.params import RenderParams
    from renderer.phantoms import shepp_logan
    from renderer.pipeline import render
    from renderer.volume import Volume
    from server.worker import warmup_scenes

    a = shepp_logan(20)
    vol = Volume((a * 200).astype(dtype) if np.dtype(dtype).kind in "iu" else a.astype(dtype), name="prewarm")
    for scene in warmup_scenes():
        for filt in ("trilinear", "zoh"):
            p = RenderParams(20.0, 30.0, 0.0, filter=filt, tf="mri_head", **scene)
            render(vol, p)
            bricks.render_bricked(vol, p, 8)  # 2 x 2 x 2: bricks cut along x are non-contiguous views


def _workers(dtype: str) -> None:
    """Read-only volumes of ``dtype`` as a render worker warms them up (whole and bricks)."""
    from server.worker import _warm_volume, warm_up

    warm_up({"v": _warm_volume(np.dtype(dtype))}, bricks=True)


def _accuracy(dtype: str) -> None:
    """The accuracy report's kernel samples (float64 data and accumulators)."""
    from renderer.accuracy import kernel_samples
    from renderer.view import View, make_geometry

    vol = np.random.default_rng(0).random((6, 6, 6)).astype(dtype)
    for filt in ("trilinear", "zoh"):
        kernel_samples(vol, make_geometry(vol.shape, View(20.0, 30.0, 0.0)), filt)


#: Dealt out JOBS[k::2]: two halves of about equal compile time.  The kernels take every
#: volume read-only (renderer._kernels.readonly), so the workers' warm-up also covers the
#: in-process tests' writable volumes; float64 volumes only occur in-process.
JOBS = [
    (_workers, "float32"), (_workers, "uint8"), (_workers, "uint16"), (_workers, "int16"),
    (_in_process, "float64"), (_accuracy, "float64"),
]


def main(argv: list[str]) -> int:
    if argv:
        k, n = int(argv[0]), int(argv[1])
        for fn, dt in JOBS[k::n]:
            t0 = time.perf_counter()
            fn(dt)
            print(f"prewarm {fn.__name__}({dt}): {time.perf_counter() - t0:.0f} s", flush=True)
        return 0
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "tests.prewarm", str(k), "2"]) for k in range(2)]
    codes = [p.wait() for p in procs]
    print(f"prewarm: numba cache filled in {time.perf_counter() - t0:.0f} s (exit codes {codes})", flush=True)
    return 0  # a failure here only means the tests compile what is missing themselves


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
