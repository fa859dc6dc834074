"""Section 4, scaling (bench/bench_mimd.py): ms per frame vs volume size and worker count,
with a least-squares cost model ms ~ a + b N^3 and its residuals."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench import bench_mimd
from bench.common import fmt_table

from .config import Config
from .plotting import plt, save


def fit_cost(sizes, ms) -> tuple[float, float, np.ndarray]:
    """Least squares ms = a + b N^3 (N^3 voxels); returns a (ms), b (ms per voxel), residuals (ms)."""
    x = np.asarray(sizes, np.float64) ** 3
    A = np.stack([np.ones_like(x), x], axis=-1)
    (a, b), *_ = np.linalg.lstsq(A, np.asarray(ms, np.float64), rcond=None)
    return float(a), float(b), np.asarray(ms) - (a + b * x)



def rows(cfg: Config) -> dict:
    t = bench_mimd.mimd_table(cfg.mimd_sizes, cfg.mimd_filters, cfg.mimd_workers, cfg.mimd_frames)
    configs = list(dict.fromkeys(r["config"] for r in t.rows))
    fits, fit_rows = {}, []
    for filt in cfg.mimd_filters:
        for c in configs:
            rs = [r for r in t.rows if r["filter"] == filt and r["config"] == c]
            sizes = [r["size"] for r in rs]
            ms = [r["ms"] for r in rs]
            if len(sizes) >= 2:
                a, b, res = fit_cost(sizes, ms)
            else:
                a, b, res = float("nan"), float("nan"), np.zeros(len(sizes))
            fits[(filt, c)] = (a, b)
            for s, m, e in zip(sizes, ms, res):
                fit_rows.append([filt, c, f"{s}^3", m, m - e, e, f"{100 * e / m:+.0f}%"])
    spread = bench_mimd.head_spread(cfg.spread_frames) if cfg.spread_frames else bench_mimd.head_spread(0)
    return {"t": t, "configs": configs, "fits": fits, "fit_rows": fit_rows, "spread": spread}


def plot(data: dict, cfg: Config, out: Path) -> list[str]:
    """ms vs N^3 with the fits; speedup vs workers; the fit's residuals."""
    t, configs, fits, fit_rows = data["t"], data["configs"], data["fits"], data["fit_rows"]
    fig, axes = plt.subplots(1, len(cfg.mimd_filters), figsize=(6 * len(cfg.mimd_filters), 4.5), squeeze=False)
    for ax, filt in zip(axes[0], cfg.mimd_filters):
        for c in configs:
            rs = [r for r in t.rows if r["filter"] == filt and r["config"] == c]
            x = np.array([r["size"] ** 3 for r in rs], np.float64)
            line = ax.plot(x, [r["ms"] for r in rs], "o", label=c)[0]
            a, b = fits[(filt, c)]
            if a == a:
                xx = np.geomspace(x.min(), x.max(), 80)
                yy = a + b * xx
                floor = 0.5 * min(r["ms"] for r in t.rows)
                ax.plot(xx, np.where(yy > floor, yy, np.nan), "-", c=line.get_color(), lw=0.8, alpha=0.7)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("voxels N^3")
        ax.set_ylabel("ms per frame (256^2 output)")
        ax.set_title(f"{filt}: points measured, lines ms = a + b N^3 (drawn where > 0)", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    png1 = save(fig, out, "scaling_size.png")
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for filt, ls in zip(cfg.mimd_filters, ("--", "-")):
        for n in cfg.mimd_sizes:
            rs = [r for r in t.rows if r["filter"] == filt and r["size"] == n and r["workers"]]
            ax.plot([r["workers"] for r in rs], [r["speedup_w1"] for r in rs], ls, marker="o", label=f"{n}^3 {filt}")
    ax.axhline(2.0, c="k", lw=0.8, ls=":")
    ax.text(1.02, 2.03, "2 cores", fontsize=8)
    ax.set_xlabel("worker processes (1 numba thread each; 4 = oversubscribed)")
    ax.set_ylabel("speedup over 1 worker (same run)")
    ax.set_xticks(list(cfg.mimd_workers))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    png2 = save(fig, out, "scaling_workers.png")
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for filt in cfg.mimd_filters:
        for c in configs:
            rs = [row for row in fit_rows if row[0] == filt and row[1] == c]
            ax.plot([int(r[2][:-2]) for r in rs], [r[5] for r in rs], marker="o", label=f"{filt}, {c}")
    ax.axhline(0.0, c="k", lw=0.8)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("N")
    ax.set_ylabel("residual ms (measured - fit)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    png3 = save(fig, out, "scaling_residuals.png")
    return [png1, png2, png3]


def markdown(data: dict, cfg: Config, pngs: list[str]) -> str:
    t, fits, fit_rows, spread = data["t"], data["fits"], data["fit_rows"], data["spread"]
    png1, png2, png3 = pngs
    fit_table = fmt_table(["filter", "run", "a (ms)", "b (ns per voxel)", "Mvoxels/s (1/b)"],
                          [[f, c, a, b * 1e6, (1e-3 / b) if b and b > 0 else float("nan")] for (f, c), (a, b) in fits.items()],
                          md=True)
    md = [
        "## 4. Scaling: volume size and worker processes",
        "",
        "**This machine has 2 cores** (see the machine line): 4 worker processes are oversubscribed, and no speedup above 2 "
        "is possible. 3-D Shepp-Logan, tf `grey`, pre-classification, no shading, octree off (the paper's Proteus numbers are "
        "the baseline algorithm). *1 proc, 1 thr* / *1 proc, 2 thr*: render() in the driver process with 1 or 2 numba threads. "
        "*W workers*: renderer.bricks with 4W bricks (bricks.plan), assigned with bricks.assign to W forked single-process "
        "executors (numba 1 thread each) over one shared-memory copy of the volume, subframes merged in the driver "
        "(bricks.merge, binary tree) and finished. Every frame is a new view (ry += 7 degrees); a brick's data region is view-independent (object space), so each "
        "worker keeps its bricks' classified regions cached across frames (its Volume's cache is bounded by bytes, "
        "renderer.volume.CACHE_BYTES; *PPS ms* summed over bricks). *visited/sample* = screen voxels whose ownership the "
        "warp tested per sample (each brick's rays are clipped to its box grown by the view's permutation displacement "
        "bound, at most 7 voxels: the per-brick overhead). The renderer's native image is the volume's bounding-sphere canvas (*native image*); each "
        "frame is resized to 256^2 after compositing (a 2-D Lanczos resize, inside the timed frame), as the paper's output. "
        f"Frames per size: {t.frames}, median after one warm-up, runs interleaved. Largest |bricked - single| pixel "
        f"difference over all frames: {t.max_diff:.1e}.",
        "",
        bench_mimd.format_mimd(t, md=True),
        "",
        "*eff. cores* = bench.machine.effective_cores() just before each (size, filter) block: 2 processes spinning at once, "
        "2 x (time alone) / (time together); below 2 the VM's second core was partly busy with someone else's work.",
        "",
        f"![ms vs size]({png1})",
        "",
        f"![speedup vs workers]({png2})",
        "",
        "**Cost model** ms = a + b N^3, least squares over the sizes, per filter and run (absolute-ms least squares: the "
        "largest volume dominates the fit, so the small sizes' relative residuals are large):",
        "",
        fit_table,
        "",
        fmt_table(["filter", "run", "size", "measured ms", "fit ms", "residual ms", "residual %"], fit_rows, md=True),
        "",
        f"![residuals]({png3})",
        "",
        "**Load balance** (bricks.spread = busiest worker's estimated work / mean):",
        "",
        "```",
        bench_mimd.format_spread(spread),
        "```",
        "",
        "The paper (Proteus, 32 i860s, Tables 3-4): speedup 6.05 / 13.24 / 22.03 (trilinear) and 2.73 / 7.80 / 17.38 (zoh) "
        "for 64^3 / 128^3 / 256^3.",
        "",
    ]
    return "\n".join(md)
