"""MIMD permutation warping (seed section 3.3): the paper's Tables 3-4 in spirit.

    python bench/bench_mimd.py [--sizes 32 64 128 256] [--frames 5] [--quick]

THIS MACHINE HAS 2 CORES (bench.machine.describe() says which): 4 worker processes are
oversubscribed on purpose, and no speedup above 2 is possible.

Per volume size (3-D Shepp-Logan, tf "grey", pre-classification, no shading, octree off:
the paper's Proteus runs were the baseline algorithm without data-dependent skipping) and
filter (zoh, trilinear), the same frames are rendered by:

* ``1 proc, 1 thr``: render() in this process with numba set to 1 thread (the serial
  baseline);
* ``1 proc, 2 thr``: render() in this process with numba's 2 threads (the kernels'
  prange loops): the other baseline;
* ``W workers`` (W = 1, 2, 4): renderer.bricks with 4 W bricks (bricks.plan), assigned by
  bricks.assign (LPT on the estimated cost) to W forked worker processes
  (``ProcessPoolExecutor(1)`` each, fork context, so the static assignment is exactly what
  runs), each with ``numba.set_num_threads(1)`` in its initializer, reading the volume from
  one ``multiprocessing.shared_memory`` block (server.shm: attached read-only by name);
  the subframes come back pickled and are merged in this process (bricks.merge, the
  binary-tree parallel product), then finished.

Speedup is over ``W = 1`` (one worker process, 4 bricks) measured in the same run; the
table also gives it over both single-process baselines.

Output: the renderer's native image is the volume's bounding-sphere canvas (fit=sphere, the
framing of the recorded figures; e.g. 458^2
pixels for 256^3, 68^2 for 32^3), not 256^2; every frame here is then resized to 256^2
(longer side; renderer.image.to_pil, Lanczos, 8 bits) after compositing, a 2-D resize that
is part of the timed frame, as the paper's "all output images are 256x256".

Frames: each frame is a new view (ry advances 7 degrees per frame from (30, 20, 10)).  A
brick's data region is an object-space box (view-independent), so each worker keeps its
bricks' classified regions in its Volume's cache across frames (bounded by bytes, 1 GiB,
renderer.volume.CACHE_BYTES); "PPS ms" (summed over bricks) shows it.  One warm-up frame per configuration at another view, then the median of the
timed frames, configurations interleaved round-robin.

Load balance (bricks.spread) on the real head: 16 bricks, 2 workers, preset mri_head with
the octree (the cost estimate counts voxels in non-empty octree leaves), with and without
balancing; also timed: frame ms and the measured busy-time spread of the two workers.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing as mp
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import fmt_table, interleaved, median, twin  # noqa: E402
from bench.machine import code_version, describe, describe_load, effective_cores  # noqa: E402
from renderer import bricks  # noqa: E402
from renderer.image import to_pil  # noqa: E402
from renderer.params import RenderParams  # noqa: E402
from renderer.phantoms import shepp_logan  # noqa: E402
from renderer.pipeline import PPS_STAGES, render  # noqa: E402
from renderer.volume import Volume  # noqa: E402

SIZES = (32, 64, 128, 256)
FILTERS = ("zoh", "trilinear")
WORKERS = (1, 2, 4)
OUT_SIZE = 256
#: timed frames per size at the default --frames 5 (scaled with --frames)
FRAMES = {32: 9, 64: 7, 128: 5, 256: 3}


def view_of(k: int) -> tuple[float, float, float]:
    if k < 0:
        return (25.0, -40.0, 5.0)  # warm-up view, not among the timed ones
    return (30.0, 20.0 + 7.0 * k, 10.0)


# ---- worker side ---------------------------------------------------------------------

_W: dict = {}


def _init(desc: dict, threads: int) -> None:
    import numba

    from server.shm import SharedVolume

    numba.set_num_threads(threads)
    sv = SharedVolume.attach(desc)
    _W["sv"] = sv
    _W["vol"] = sv.volume()


def _render_bin(tasks) -> tuple[list, float]:
    t0 = time.perf_counter()
    parts = [bricks.render_part(_W["vol"], t) for t in tasks]
    return parts, (time.perf_counter() - t0) * 1e3


def _threads() -> int:
    import numba

    return numba.get_num_threads()


_SHARE_INDEX = [0]


@contextmanager
def shared(vol: Volume):
    """One shared-memory copy of ``vol`` (server.shm), unlinked on exit."""
    from server.shm import share

    _SHARE_INDEX[0] += 1
    sv = share(vol, index=1000 + _SHARE_INDEX[0])
    try:
        yield sv
    finally:
        sv.close()


@contextmanager
def worker_pools(sv, workers: int, threads: int = 1):
    """``workers`` single-process fork executors over the shared volume ``sv``."""
    ctx = mp.get_context("fork")
    pools = [cf.ProcessPoolExecutor(1, mp_context=ctx, initializer=_init, initargs=(sv.descriptor(), threads))
             for _ in range(workers)]
    try:
        yield pools
    finally:
        for p in pools:
            p.shutdown(wait=True)


class BrickFrames:
    """Render frames of ``vol`` through bricks on a set of worker pools."""

    def __init__(self, vol: Volume, pools, params: RenderParams, bricks_per_worker: int = 4,
                 balance: bool = True, out_size: int | None = OUT_SIZE, views=view_of):
        self.vol, self.pools, self.params = vol, pools, params
        self.P = bricks_per_worker * len(pools)
        self.balance, self.out_size, self.views = balance, out_size, views

    def __call__(self, k: int) -> dict:
        v = self.views(k)
        p = self.params.with_(rx=v[0], ry=v[1], rz=v[2])
        t0 = time.perf_counter()
        tasks = bricks.plan(self.vol, p, self.P)
        bins = bricks.assign(tasks, len(self.pools), balance=self.balance)
        futs = [pool.submit(_render_bin, b) for pool, b in zip(self.pools, bins)]
        res = [f.result() for f in futs]
        t1 = time.perf_counter()
        parts = [q for r, _ in res for q in r]
        merged = bricks.merge(parts, p, tasks[0].grid)
        img = bricks.finish(self.vol, p, merged)
        t2 = time.perf_counter()
        pic = to_pil(img, self.out_size) if self.out_size else None
        t3 = time.perf_counter()
        pps = sum(s.ms for q in parts for s in q.stages if s.name != "warp_composite")
        warp = sum(s.ms for q in parts for s in q.stages if s.name == "warp_composite")
        busy = [ms for _, ms in res]
        owned = sum(q.subframe.owned for q in parts)
        return {"visit_ratio": sum(q.subframe.visited for q in parts) / max(owned, 1),"parallel_ms": (t1 - t0) * 1e3, "merge_ms": (t2 - t1) * 1e3, "resize_ms": (t3 - t2) * 1e3,
                "pps_ms": pps, "warp_ms": warp, "busy": busy, "spread": bricks.spread(bins),
                "image": img, "size": pic.size if pic else img.shape[1::-1], "native": img.shape[:2]}


class SingleFrames:
    """render() in this process with ``threads`` numba threads, resized like the bricks."""

    def __init__(self, vol: Volume, params: RenderParams, threads: int, out_size: int | None = OUT_SIZE, views=view_of):
        self.vol, self.params, self.threads, self.out_size, self.views = vol, params, threads, out_size, views

    def __call__(self, k: int) -> dict:
        import numba

        numba.set_num_threads(self.threads)
        v = self.views(k)
        res = render(self.vol, self.params.with_(rx=v[0], ry=v[1], rz=v[2]))
        pic = to_pil(res.image, self.out_size) if self.out_size else None
        return {"visit_ratio": res.visited / max(res.samples, 1),
                "pps_ms": sum(s.ms for s in res.stages if s.name in PPS_STAGES),
                "warp_ms": res.stage("warp_composite").ms, "image": res.image,
                "size": pic.size if pic else res.image.shape[1::-1], "native": res.image.shape[:2]}


@dataclass
class MimdTable:
    rows: list[dict]
    frames: dict
    max_diff: float = 0.0  # largest |bricked - single| pixel difference seen
    extra: dict = field(default_factory=dict)


def mimd_table(sizes=SIZES, filters=FILTERS, workers=WORKERS, frames: dict | int | None = None,
               bricks_per_worker: int = 4, out_size: int = OUT_SIZE, tf: str = "grey") -> MimdTable:
    """ms per frame for every (size, filter) x (1 thr, 2 thr, W workers), interleaved."""
    import numba

    top = numba.get_num_threads()
    two = min(2, numba.config.NUMBA_NUM_THREADS)
    rows, used, worst = [], {}, 0.0
    for n in sizes:
        nf = frames if isinstance(frames, int) else (frames or FRAMES).get(n, 3)
        used[n] = nf
        vol = Volume(shepp_logan(n), name=f"shepp_logan{n}")
        vol.stats  # noqa: B018 (computed once, before the fork: workers receive it)
        for filt in filters:
            eff = effective_cores()
            base = RenderParams(filter=filt, classification="pre", tf=tf, octree="off", fit="sphere")
            stack = []
            try:
                cm = shared(vol)
                sv = cm.__enter__()
                stack.append(cm)
                configs = {"1 proc, 1 thr": SingleFrames(twin(vol, "1"), base, 1, out_size),
                           f"1 proc, {two} thr": SingleFrames(twin(vol, "2"), base, two, out_size)}
                for w in workers:
                    cm = worker_pools(sv, w)
                    pools = cm.__enter__()
                    stack.append(cm)
                    configs[f"{w} workers"] = BrickFrames(vol, pools, base, bricks_per_worker, True, out_size)
                t = interleaved(configs, nf)
            finally:
                for cm in reversed(stack):
                    cm.__exit__(None, None, None)
                numba.set_num_threads(top)
            ref = t.out["1 proc, 1 thr"]
            for k in range(nf):
                for w in workers:
                    worst = max(worst, float(np.abs(t.out[f"{w} workers"][k]["image"] - ref[k]["image"]).max()))
            w1 = t.med(f"{workers[0]} workers")
            s1, s2 = t.med("1 proc, 1 thr"), t.med(f"1 proc, {two} thr")
            for name, outs in t.out.items():
                ms = t.med(name)
                row = {"size": n, "filter": filt, "config": name, "ms": ms, "speedup_w1": w1 / ms,
                       "vs_1thr": s1 / ms, "vs_2thr": s2 / ms, "pps_ms": median(o["pps_ms"] for o in outs),
                       "warp_ms": median(o["warp_ms"] for o in outs), "visit": median(o["visit_ratio"] for o in outs),
                       "native": outs[0]["native"],
                       "out": outs[0]["size"], "mvox": n**3 / ms / 1e3, "frames": nf,
                       "workers": 0 if name.startswith("1 proc") else int(name.split()[0]),
                       "threads": 1 if name == "1 proc, 1 thr" else (two if name.startswith("1 proc") else 1),
                       "eff_cores": eff}
                if "merge_ms" in outs[0]:
                    row["merge_ms"] = median(o["merge_ms"] for o in outs)
                    row["parallel_ms"] = median(o["parallel_ms"] for o in outs)
                    busy = [o["busy"] for o in outs]
                    row["busy_spread"] = median(max(b) / (sum(b) / len(b)) for b in busy)
                rows.append(row)
            del t, configs
        del vol
    return MimdTable(rows, used, worst)


def format_mimd(t: MimdTable, md: bool = False) -> str:
    head = ["size", "filter", "run", "ms/frame", "speedup vs 1 worker", "vs 1 proc 1 thr", "vs 1 proc 2 thr",
            "PPS ms", "warp ms", "visited/sample", "merge+finish ms", "Mvox/s", "native image", "frames", "eff. cores"]
    rows = []
    for r in t.rows:
        rows.append([f"{r['size']}^3", r["filter"], r["config"], r["ms"],
                     f"{r['speedup_w1']:.2f}x" if r["workers"] else "-", f"{r['vs_1thr']:.2f}x", f"{r['vs_2thr']:.2f}x",
                     r["pps_ms"], r["warp_ms"], r["visit"], r.get("merge_ms", float("nan")), r["mvox"],
                     f"{r['native'][1]}x{r['native'][0]}", r["frames"], f"{r['eff_cores']:.2f}"])
    return fmt_table(head, rows, md)


def head_spread(frames: int = 4, views=None) -> dict:
    """bricks.spread on the real head, 16 bricks, 2 workers, balanced vs contiguous; timed."""
    from server.volumes import builtin_head

    head = builtin_head()
    head.stats  # noqa: B018
    p = RenderParams(20, -30, 10, tf="mri_head")
    tasks = bricks.plan(head, p, 16)
    out = {"balanced": bricks.spread(bricks.assign(tasks, 2)),
           "contiguous": bricks.spread(bricks.assign(tasks, 2, balance=False)),
           "costs": [t.cost for t in tasks]}
    if frames:
        vs = views or (lambda k: (20.0, -30.0 + 9.0 * max(k, 0), 10.0))
        with shared(head) as sv, worker_pools(sv, 2) as pools_a, worker_pools(sv, 2) as pools_b:
            t = interleaved({"balanced": BrickFrames(head, pools_a, p, 8, True, None, vs),
                             "contiguous": BrickFrames(head, pools_b, p, 8, False, None, vs)}, frames)
        for k in ("balanced", "contiguous"):
            outs = t.out[k]
            out[f"{k}_ms"] = t.med(k)
            out[f"{k}_busy_spread"] = median(max(o["busy"]) / (sum(o["busy"]) / 2) for o in outs)
            out[f"{k}_est_spread_frames"] = median(o["spread"] for o in outs)
            out[f"{k}_pps_ms"] = median(o["pps_ms"] for o in outs)
            out[f"{k}_warp_ms"] = median(o["warp_ms"] for o in outs)
        out["frames"] = frames
    return out


def format_spread(s: dict) -> str:
    lines = [f"head 84x128x128, tf mri_head (octree cost estimate), 16 bricks, 2 workers, view (20, -30, 10):",
             f"  estimated spread (busiest worker / mean): balanced {s['balanced']:.3f}, contiguous {s['contiguous']:.3f}"]
    if "balanced_ms" in s:
        lines.append(f"  timed over {s['frames']} frames (ry advancing 9 deg/frame), native image, 2 worker processes x 1 thread:")
        for k in ("balanced", "contiguous"):
            lines.append(f"    {k:10s}: {s[f'{k}_ms']:.1f} ms/frame, estimated spread {s[f'{k}_est_spread_frames']:.3f}, "
                         f"measured busy-time spread {s[f'{k}_busy_spread']:.3f}; summed over bricks: "
                         f"PPS {s[f'{k}_pps_ms']:.0f} ms, warp {s[f'{k}_warp_ms']:.0f} ms")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--frames", type=int, default=5, help="timed frames for 128^3 (others scaled: 32^3 9, 64^3 7, 256^3 3)")
    ap.add_argument("--quick", action="store_true", help="32^3 and 64^3, 3 frames")
    ns = ap.parse_args(argv)
    sizes = [32, 64] if ns.quick else ns.sizes
    frames = {n: max(2, round(FRAMES.get(n, 3) * ns.frames / 5)) for n in sizes}
    if ns.quick:
        frames = {n: 3 for n in sizes}
    print(f"# machine: {describe()}")
    print(f"# {code_version()}")
    print(f"# before: {describe_load()}")
    print("# THIS MACHINE HAS 2 CORES: 4 workers are oversubscribed; no speedup above 2 is possible.")
    print("# eff. cores = bench.machine.effective_cores() measured just before each (size, filter) block: the VM is")
    print("#   shared (other developers run test suites on it), so the second core is often partly busy elsewhere.")
    print("# Shepp-Logan, tf grey, pre, no shading, octree off; bricks = 4 x workers; each worker 1 numba thread;")
    print(f"# output resized to {OUT_SIZE}^2 (longer side) after compositing, from the native bounding-sphere canvas;")
    print(f"# frames per size {frames} (each a new view), median after 1 warm-up, runs interleaved")
    t = mimd_table(sizes, frames=frames)
    print(format_mimd(t))
    print(f"# largest |bricked - single-process| pixel difference over all frames: {t.max_diff:.2e}")
    print()
    print(format_spread(head_spread(2 if ns.quick else 6)), flush=True)
    print(f"# after: {describe_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
