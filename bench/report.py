"""The accuracy and performance report: regenerates docs/accuracy.md and its PNG plots.

    python bench/report.py [--quick] [--out docs]        (make report)

Sections:
  1. Fig. 2 measured: resampling error per ray of zoh, one-pass trilinear and multipass
     shears on an analytic sphere and cube at several angles (error maps + table).
  2. Table 2 measured (bench/bench_octree.py): octree threshold vs RMS error and time on
     the real head; Table 1 analog on Shepp-Logan phantoms; a Fig. 11 analog.
  3. Every accuracy knob against a highest-quality reference: one table + a Pareto plot.
  4. Scaling (bench/bench_mimd.py): ms per frame vs volume size and worker count, with a
     least-squares cost model ms ~ a + b N^3 and its residuals.
  5. Stability: the hard-case angles on odd/even/degenerate shapes (NaN/min/max,
     bijection of the permutation) and continuity across the 90/180 degree switches.

Everything is recomputed from scratch on every run (nothing is read from earlier runs);
all timings are medians over repeated frames after warm-up, interleaved with the baseline
they are compared with (bench/common.py).  ``--quick`` is a smaller run (about a minute).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402

from bench import bench_mimd, bench_octree  # noqa: E402
from bench.common import fmt_table, interleaved, median, pooled_rms, rms255, to_reference_grid, twin  # noqa: E402
from bench.machine import code_version, describe, describe_load  # noqa: E402
from renderer.accuracy import METHODS, measure  # noqa: E402
from renderer.phantoms import Cube, Sphere  # noqa: E402
from renderer.pipeline import RenderParams, render  # noqa: E402
from renderer.view import View, make_geometry, permute, unpermute  # noqa: E402
from renderer.volume import Volume  # noqa: E402

#: Off-centre shapes of tests/renderer/test_accuracy.py (grid-aligned kinks would make
#: trilinear exact on the cube and the comparison a foregone conclusion).
FIG2_OFFSET = np.array([0.23, -0.17, 0.31])


def head_full() -> Volume:
    from server.volumes import builtin_head

    return builtin_head()


def head_small() -> Volume:
    """The real head subsampled by 4 per axis (21x32x32), for smoke tests."""
    h = head_full()
    return Volume(np.ascontiguousarray(h.data[::4, ::4, ::4]), tuple(4 * s for s in h.spacing), name="mri_head_small",
                  modality="MRI")


@dataclass
class Config:
    name: str
    fig2_n: int = 64
    fig2_angles: tuple = ((30.0, 0.0, 0.0), (0.0, 0.0, 30.0), (20.0, 35.0, 50.0), (100.0, -45.0, 170.0))
    head: Callable[[], Volume] = head_full
    t2_views: tuple = bench_octree.HEAD_VIEWS
    t2_frames: int = 3  # per view
    t1_sizes: tuple = (128, 256)
    t1_views: tuple = bench_octree.PHANTOM_VIEWS
    t1_frames: int = 2  # per view
    knob_views: tuple = ((90.0, 0.0, 0.0), (60.0, -30.0, 20.0), (120.0, 40.0, -30.0))
    knob_frames: int = 2  # per view
    mimd_sizes: tuple = (32, 64, 128, 256)
    mimd_filters: tuple = ("zoh", "trilinear")
    mimd_workers: tuple = (1, 2, 4)
    mimd_frames: dict | int = field(default_factory=lambda: {32: 7, 64: 5, 128: 4, 256: 3})
    spread_frames: int = 4
    stab_shapes: tuple | None = None  # None: tests.conftest.SHAPES
    stab_angles: tuple | None = None  # None: tests.conftest.SPECIAL_ANGLES
    cont_head: bool = True


FULL = Config("full")
QUICK = Config(
    "quick", fig2_n=32, fig2_angles=((30.0, 0.0, 0.0), (20.0, 35.0, 50.0)), t2_views=bench_octree.HEAD_VIEWS[:2],
    t2_frames=1, t1_sizes=(128,), t1_views=bench_octree.PHANTOM_VIEWS[:2], t1_frames=1,
    knob_views=((90.0, 0.0, 0.0),), knob_frames=2, mimd_sizes=(32, 64, 128), mimd_frames=3, spread_frames=2,
)


def tiny() -> Config:
    """Smallest inputs that still exercise every section (tests/bench/test_report_quick.py)."""
    return Config(
        "tiny", fig2_n=16, fig2_angles=((30.0, 0.0, 0.0), (20.0, 35.0, 50.0)), head=head_small,
        t2_views=bench_octree.HEAD_VIEWS[:1], t2_frames=1, t1_sizes=(16,), t1_views=bench_octree.PHANTOM_VIEWS[:1],
        t1_frames=1, knob_views=((90.0, 0.0, 0.0),), knob_frames=1, mimd_sizes=(16, 24), mimd_filters=("trilinear",),
        mimd_workers=(1, 2), mimd_frames=1, spread_frames=0, stab_shapes=((16, 16, 16), (1, 1, 1), (12, 7, 20)),
        stab_angles=(0.0, 90.0), cont_head=False,
    )


def _save(fig, out: Path, name: str) -> str:
    fig.savefig(out / name, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name


# ---- 1. Fig. 2 ---------------------------------------------------------------------------


def fig2_shape(name: str, n: int):
    c = tuple((n - 1) / 2.0 + FIG2_OFFSET)
    return Sphere(c, 0.35 * n) if name == "sphere" else Cube(c, 0.25 * n + 0.3)


def section_fig2(cfg: Config, out: Path) -> str:
    n = cfg.fig2_n
    rows, pngs = [], []
    for shape_name in ("sphere", "cube"):
        shp = fig2_shape(shape_name, n)
        vol = shp.volume((n, n, n))
        accs = [measure(shp, vol, View(*a)) for a in cfg.fig2_angles]
        for a, acc in zip(cfg.fig2_angles, accs):
            for m in METHODS:
                s = acc.stats[m]
                rows.append([shape_name, str(tuple(int(x) if float(x).is_integer() else x for x in a)), m, s["point_rms"],
                             s["point_max"], s["line_rms"], s["line_max"], s["sample_rms"]])
        na = len(accs)
        fig, axes = plt.subplots(len(METHODS), na, figsize=(2.3 * na + 0.8, 2.3 * len(METHODS)), squeeze=False)
        for j, (a, acc) in enumerate(zip(cfg.fig2_angles, accs)):
            vmax = max(float(acc.point_error[m].max()) for m in METHODS) or 1.0
            for i, m in enumerate(METHODS):
                ax = axes[i, j]
                im = ax.imshow(acc.point_error[m], cmap="gray_r", vmin=0.0, vmax=vmax, interpolation="nearest")
                ax.set_xticks([])
                ax.set_yticks([])
                if i == 0:
                    ax.set_title(f"view {tuple(a)}\nmax {vmax:.2f}", fontsize=8)
                if j == 0:
                    ax.set_ylabel(m, fontsize=9)
            fig.colorbar(im, ax=list(axes[:, j]), fraction=0.05, pad=0.02, shrink=0.8)
        fig.suptitle(f"{shape_name} {n}^3: sum along each ray of |estimate - exact| (black = column max)", fontsize=9)
        pngs.append(_save(fig, out, f"fig2_{shape_name}.png"))
    head = ["shape", "view (rx, ry, rz)", "method", "point RMS", "point max", "line RMS", "line max", "sample RMS"]
    md = [
        "## 1. Fig. 2 measured: one-pass zoh / trilinear vs multipass resampling",
        "",
        f"Analytic shapes sampled on {n}^3 (renderer.phantoms: sphere radius 0.35 n, cube half-edge 0.25 n + 0.3, both with a "
        f"1-voxel linear edge ramp, centred ({', '.join(f'{v:g}' for v in FIG2_OFFSET)}) voxels off the volume centre), measured by "
        "renderer.accuracy.measure: every object voxel goes to its permutation screen voxel, whose exact reconstruction point "
        "each method estimates (zero-order hold; one-pass trilinear; multipass = the 1-D linear shears of renderer.multipass). "
        "**Point** error = the paper's Fig. 2 image: sum along each ray of |estimate - exact value|; **line** error = |sum of "
        "the estimates along the ray - exact line integral| (it contains the unit-step quadrature error common to all methods); "
        "**sample** RMS = RMS over all samples. RMS and max over rays that carry a sample. Volume values are in [0, 1].",
        "",
        *[f"![Fig. 2 {p}]({p})" for p in pngs],
        "",
        "Error maps: rows zoh / trilinear / multipass, one column per view, shared grey scale per column (black = the "
        "largest error in that column, as in the paper's Fig. 2).",
        "",
        fmt_table(head, rows, md=True),
        "",
    ]
    return "\n".join(md)


# ---- 2. Table 2 / Table 1 ---------------------------------------------------------------


def section_octree(cfg: Config, out: Path) -> str:
    head = cfg.head()
    t2 = bench_octree.table2(head, cfg.t2_views, cfg.t2_frames)
    t1 = bench_octree.table1(cfg.t1_sizes, cfg.t1_views, cfg.t1_frames)
    # Fig. 11 analog: the images at the first view, and their differences x10
    labels = ["none", *bench_octree.THRESHOLDS]
    fig, axes = plt.subplots(2, len(labels), figsize=(2.2 * len(labels), 4.6), squeeze=False)
    base = t2.images[("pre", "none")]
    for j, lab in enumerate(labels):
        img = t2.images[("pre", lab)]
        axes[0, j].imshow(np.clip(img[..., :3], 0, 1))
        axes[0, j].set_title("no octree" if lab == "none" else f"threshold {lab}", fontsize=9)
        d = np.abs(img[..., :3] - base[..., :3]).max(axis=-1) * 255.0
        axes[1, j].imshow(d, cmap="magma", vmin=0, vmax=25.5)
        axes[1, j].set_title(f"|diff| max {d.max():.1f}/255", fontsize=8)
        for ax in axes[:, j]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"head, pre-classification, view {cfg.t2_views[0]}; bottom: |image - no-octree image| (full scale = 25.5/255)",
                 fontsize=9)
    png = _save(fig, out, "fig11_octree.png")
    md = [
        "## 2. Table 2 measured: octree threshold vs quality and time",
        "",
        f"The real MRI head ({head.shape[0]}x{head.shape[1]}x{head.shape[2]} uint8, spacing {head.spacing} mm), preset "
        "`mri_head` (bone/soft-tissue-like), trilinear, no shading, octree forced on (`octree=on`); the baseline is the same "
        "scene with `octree=off` in the same run. Threshold on the 0-255 opacity scale: a leaf is empty when its largest "
        "opacity is <= threshold/255. RMS error of the picture against the no-octree picture of the same view, 0-255 scale "
        f"(premultiplied RGB over black, unrounded), pooled over {len(cfg.t2_views)} views {list(cfg.t2_views)}; "
        f"{t2.frames} timed frames per setting (median, after one warm-up; settings interleaved). *frame ms* = the whole "
        "render() with its cached classification and tree; *warp ms* = the warp_composite stage; *build ms* = building the "
        "tree once (cached per volume, TF, step and threshold, so not part of a frame).",
        "",
        bench_octree.format_table2(t2, md=True),
        "",
        "The paper (16K MasPar MP-2, its own brain data): RMS 0.868 / 0.922 / 2.741 / 2.968 / 7.218 and 83 / 78 / 36 / 32 / 20 % "
        "of the baseline for thresholds 0 / 1 / 5 / 10 / 50. Here threshold 0 is exact by construction (empty leaves hold "
        "only zero opacity), so its error is 0.",
        "",
        f"![Fig. 11 analog]({png})",
        "",
        f"**Table 1 analog** (Shepp-Logan phantoms, tf `grey`, trilinear, pre-classification; {t1.frames} timed frames per "
        f"setting over views {list(cfg.t1_views)}):",
        "",
        bench_octree.format_table1(t1, md=True),
        "",
        "The paper's Table 1 (threshold 50, 16K MP-2): 128^3 78 vs 282 ms (3.60x), 256^3 436 vs 2199 ms (5.04x).",
        "",
    ]
    return "\n".join(md)


# ---- 3. knobs ------------------------------------------------------------------------------

KNOB_BASE = dict(filter="trilinear", classification="post", shading=True, gradient="central", ert=1.0, octree="off",
                 octree_threshold=0.0, sampling=1.0, tf="mri_head")
#: (knob, setting, changes from KNOB_BASE)
KNOBS = (
    ("reference", "trilinear, post, shaded, central, sampling 2", dict(sampling=2.0)),
    ("sampling", "1 (base: every other knob at the reference)", {}),
    ("filter", "zoh", dict(filter="zoh")),
    ("classification", "pre", dict(classification="pre")),
    ("gradient", "sobel", dict(gradient="sobel")),
    ("shading", "off", dict(shading=False)),
    ("ert", "0.99", dict(ert=0.99)),
    ("ert", "0.95", dict(ert=0.95)),
    ("ert", "0.9", dict(ert=0.9)),
    ("octree", "threshold 0", dict(octree="on", octree_threshold=0.0)),
    ("octree", "threshold 1", dict(octree="on", octree_threshold=1.0)),
    ("octree", "threshold 5", dict(octree="on", octree_threshold=5.0)),
    ("octree", "threshold 10", dict(octree="on", octree_threshold=10.0)),
    ("octree", "threshold 50", dict(octree="on", octree_threshold=50.0)),
    ("sampling", "0.5", dict(sampling=0.5)),
    ("combined", "zoh + pre + ert 0.95 + octree 10", dict(filter="zoh", classification="pre", ert=0.95, octree="on",
                                                          octree_threshold=10.0)),
    ("combined", "same at sampling 0.5", dict(filter="zoh", classification="pre", ert=0.95, octree="on",
                                              octree_threshold=10.0, sampling=0.5)),
)


def knob_table(head: Volume, views, frames: int) -> list[dict]:
    params = {i: RenderParams(**{**KNOB_BASE, **ch}) for i, (_, _, ch) in enumerate(KNOBS)}

    def frame(i):
        vol = twin(head, f"k{i}")

        def fn(k):
            v = views[k % len(views)] if k >= 0 else views[0]
            return render(vol, params[i].with_(rx=v[0], ry=v[1], rz=v[2]))
        return fn

    t = interleaved({i: frame(i) for i in params}, frames * len(views))
    ref = t.out[0]
    rows = []
    for i, (knob, setting, ch) in enumerate(KNOBS):
        outs = t.out[i]
        errs = [rms255(to_reference_grid(outs[k].image, outs[k].geometry, ref[k].geometry), ref[k].image)
                for k in range(len(views))]
        ms = t.med(i)
        rows.append({"knob": knob, "setting": setting, "rms": pooled_rms(errs), "ms": ms,
                     "mvox": head.data.size / ms / 1e3, "samples": int(median(r.samples for r in outs[: len(views)])),
                     "canvas": outs[0].image.shape[:2], "pct": 100.0 * ms / t.med(1)})
    return rows


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the (ms, error) points no other point beats in both (lower is better)."""
    front = []
    for i, (x, y) in enumerate(points):
        if not any((x2 <= x and y2 <= y) and (x2 < x or y2 < y) for j, (x2, y2) in enumerate(points) if j != i):
            front.append(i)
    return sorted(front, key=lambda i: points[i][0])


def section_knobs(cfg: Config, out: Path) -> str:
    head = cfg.head()
    rows = knob_table(head, cfg.knob_views, cfg.knob_frames)
    pts = [(r["ms"], r["rms"]) for r in rows]
    front = pareto(pts)
    fig, (ax, kx) = plt.subplots(1, 2, figsize=(11, 5.5), gridspec_kw={"width_ratios": [3, 1.5]})
    for i, r in enumerate(rows):
        on = i in front
        ax.scatter(r["ms"], r["rms"], s=42 if on else 24, c="tab:red" if on else "tab:blue", zorder=3)
        ax.annotate(str(i), (r["ms"], r["rms"]), fontsize=7, xytext=(3, 3 + 7 * (i % 2)), textcoords="offset points")
    fx = [pts[i][0] for i in front]
    fy = [pts[i][1] for i in front]
    ax.step(fx, fy, where="post", c="tab:red", lw=1.2, label="Pareto frontier")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("ms per frame (median, log scale)")
    ax.set_ylabel("RMS error vs reference (0-255)")
    ax.set_title("knobs on the head: error vs time (red: on the Pareto frontier)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    kx.axis("off")
    key = "\n".join(f"{i:2d}{'*' if i in front else ' '} {r['knob']}: {r['setting'][:30]}" for i, r in enumerate(rows))
    kx.text(0.0, 1.0, key, family="monospace", fontsize=6.5, va="top", transform=kx.transAxes)
    png = _save(fig, out, "knobs_pareto.png")
    table = fmt_table(
        ["knob", "setting", "RMS err vs reference (0-255)", "ms/frame", "% of base", "Mvoxels/s", "samples", "canvas", "Pareto"],
        [[r["knob"], r["setting"], r["rms"], r["ms"], f"{r['pct']:.0f}%", r["mvox"], r["samples"],
          f"{r['canvas'][1]}x{r['canvas'][0]}", "yes" if i in front else ""] for i, r in enumerate(rows)], md=True)
    md = [
        "## 3. Accuracy knobs against a highest-quality reference",
        "",
        f"The head, preset `mri_head`, {len(cfg.knob_views)} views {list(cfg.knob_views)}, {cfg.knob_frames * len(cfg.knob_views)} "
        "timed frames per setting (median after one warm-up, all settings interleaved). **Reference**: trilinear, "
        "post-classification, shading on (Phong headlight, central differences), no early ray termination, no octree, "
        "sampling 2 (twice the samples per mm on a virtual grid of half the smallest spacing, opacity corrected per step). "
        "**Base** = the reference at sampling 1; every other row changes one knob of the base (the last two combine several). "
        "Error = RMS on the 0-255 picture scale against the reference, on the reference's pixel grid: a render at another "
        "sampling has a canvas of another size, so it is resampled bilinearly onto the reference grid through the exact "
        "screen centres c_s (bench/common.py to_reference_grid), which adds the interpolation error of the coarser grid to "
        "every sampling-1 row alike. Mvoxels/s = data voxels (84x128x128) per second of frame time.",
        "",
        table,
        "",
        "\"shading off\" is not an approximation of the shaded picture but another picture; its error says how much shading "
        "changes the image. The octree rows use `octree=on`; at threshold 0 the tree is exact, so its error equals the base's.",
        "",
        f"![Pareto plot]({png})",
        "",
    ]
    return "\n".join(md)


# ---- 4. scaling ---------------------------------------------------------------------------


def fit_cost(sizes, ms) -> tuple[float, float, np.ndarray]:
    """Least squares ms = a + b N^3 (N^3 voxels); returns a (ms), b (ms per voxel), residuals (ms)."""
    x = np.asarray(sizes, np.float64) ** 3
    A = np.stack([np.ones_like(x), x], axis=-1)
    (a, b), *_ = np.linalg.lstsq(A, np.asarray(ms, np.float64), rcond=None)
    return float(a), float(b), np.asarray(ms) - (a + b * x)


def section_scaling(cfg: Config, out: Path) -> str:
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
    # plots: ms vs N^3 with fits; speedup vs workers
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
    png1 = _save(fig, out, "scaling_size.png")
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
    png2 = _save(fig, out, "scaling_workers.png")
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
    png3 = _save(fig, out, "scaling_residuals.png")
    spread = bench_mimd.head_spread(cfg.spread_frames) if cfg.spread_frames else bench_mimd.head_spread(0)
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


# ---- 5. stability ---------------------------------------------------------------------


def _triples(angles) -> list[tuple[float, float, float]]:
    """Each angle about each axis alone, all three equal, and mixed (tests.conftest.angle_triples)."""
    angles = tuple(angles)
    out = []
    for i, a in enumerate(angles):
        out += [(a, 0.0, 0.0), (0.0, a, 0.0), (0.0, 0.0, a), (a, a, a)]
        out.append((a, angles[(i + 7) % len(angles)], angles[(i + 13) % len(angles)]))
    return out


STAB_SCENES = (dict(filter="zoh", classification="pre"), dict(filter="trilinear", classification="post", shading=True),
               dict(mode="mip"), dict(mode="average", filter="zoh"))


def stability_rows(shapes, angles, seed: int = 20261214) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    triples = _triples(angles)
    for shape in shapes:
        vol = Volume(rng.uniform(0, 1, shape).astype(np.float32))
        nz, ny, nx = shape
        z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
        q = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=-1)
        renders = nan = assoc = 0
        lo, hi = np.inf, -np.inf
        dup = rt = clipped = 0
        for tr in triples:
            g = make_geometry(shape, View(*tr))
            s = permute(g, q)
            dup += int(np.unique(s, axis=0).shape[0] != q.shape[0])
            rt += int(not np.array_equal(unpermute(g, s), q))
            clipped += int(not ((s >= 0).all() and (s < g.ns).all()))
            for sc in STAB_SCENES:
                img = render(vol, RenderParams(*tr, tf="grey", **sc)).image
                renders += 1
                fin = np.isfinite(img)
                nan += int((~fin).sum())
                if fin.any():
                    lo, hi = min(lo, float(img[fin].min())), max(hi, float(img[fin].max()))
                assoc += int((img[..., :3] > img[..., 3:4] + 1e-6).any())
        rows.append({"shape": shape, "views": len(triples), "renders": renders, "nonfinite": nan, "min": lo, "max": hi,
                     "assoc": assoc, "dup": dup, "roundtrip": rt, "clipped": clipped})
    return rows


def continuity_rows(volumes: dict[str, Volume]) -> list[dict]:
    rows = []
    for name, vol in volumes.items():
        tf = "mri_head" if name.startswith("head") else "grey"
        for axis in (0, 1, 2):
            for at, eps in ((90.0, 1e-6), (-90.0, 1e-6), (180.0, 1e-9)):
                def img(angle):
                    ang = [10.0, -20.0, 30.0]
                    ang[axis] = angle
                    return render(vol, RenderParams(*ang, tf=tf, filter="trilinear")).image
                below, above = img(at - eps), img(at + eps)
                cross = rms255(below, above)
                step_lo = rms255(img(at - eps - 0.01), below)
                step_hi = rms255(above, img(at + eps + 0.01))
                rows.append({"volume": name, "axis": "xyz"[axis], "at": at, "eps": eps, "cross": cross,
                             "step_below": step_lo, "step_above": step_hi, "ok": cross <= min(step_lo, step_hi)})
    return rows


def section_stability(cfg: Config, out: Path) -> str:
    from tests.conftest import SHAPES, SPECIAL_ANGLES

    shapes = cfg.stab_shapes or SHAPES
    angles = cfg.stab_angles or SPECIAL_ANGLES
    srows = stability_rows(shapes, angles)

    vols = {"random 14x15x16": Volume(np.random.default_rng(3).uniform(0, 1, (14, 15, 16)).astype(np.float32))}
    if cfg.cont_head:
        vols["head 84x128x128"] = cfg.head()
    crows = continuity_rows(vols)
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    labels = [f"{r['volume'][:6]} {r['axis']} {r['at']:g}" for r in crows]
    xs = np.arange(len(crows))
    floor = 1e-12
    ax.bar(xs - 0.2, [max(r["cross"], floor) for r in crows], 0.4, label="across the switch (2 eps apart)")
    ax.bar(xs + 0.2, [max(min(r["step_below"], r["step_above"]), floor) for r in crows], 0.4, label="0.01 degree step")
    ax.set_yscale("log")
    ax.set_xticks(xs)
    ax.set_xticklabels(labels, rotation=70, fontsize=6)
    ax.set_ylabel("RMS difference (0-255)")
    ax.set_title(f"continuity at the interval switches (values below {floor:g} drawn at {floor:g})", fontsize=9)
    ax.legend(fontsize=7)
    png = _save(fig, out, "continuity.png")
    md = [
        "## 5. Stability: hard angles, odd and degenerate shapes, interval switches",
        "",
        f"Every special angle of tests/conftest.py ({len(angles)} angles: {', '.join(repr(float(a)) for a in angles)}) about each "
        "axis alone, about all three, and mixed with two others (tests.conftest.angle_triples), on random uniform volumes "
        f"of the shapes {', '.join('x'.join(map(str, s)) for s in shapes)} ([z, y, x]); per view {len(STAB_SCENES)} scenes "
        "(zoh + pre; trilinear + post + shading; MIP; average). *non-finite* = NaN/inf pixel values over all renders; "
        "*min/max* over all pixel values; *colour > alpha* = renders with an associated colour above its alpha. "
        "Bijection per view: *duplicates* = views where two object voxels share a screen voxel "
        "(renderer.view.permute, np.unique); *round trip* = views where unpermute(permute(q)) != q; *clipped* = views "
        "where a voxel leaves the screen box.",
        "",
        fmt_table(["shape", "views", "renders", "non-finite", "min", "max", "colour > alpha", "duplicates", "round trip",
                   "clipped"],
                  [["x".join(map(str, r["shape"])), r["views"], r["renders"], r["nonfinite"], r["min"], r["max"], r["assoc"],
                    r["dup"], r["roundtrip"], r["clipped"]] for r in srows], md=True),
        "",
        "**Continuity** (the paper's interval switch at |theta| = 90 and the reduction at 180): the other two angles fixed "
        "at (10, -20, 30), trilinear; RMS difference (0-255 picture scale) between the renders at `at - eps` and `at + eps` "
        "against a 0.01 degree step on either side; *ok* = the switch changes the picture no more than the smaller step.",
        "",
        fmt_table(["volume", "axis", "at", "eps", "RMS across", "RMS 0.01 deg below", "RMS 0.01 deg above", "ok"],
                  [[r["volume"], r["axis"], f"{r['at']:g}", f"{r['eps']:g}", r["cross"], r["step_below"], r["step_above"],
                    "yes" if r["ok"] else "NO"] for r in crows], md=True),
        "",
        f"![continuity]({png})",
        "",
    ]
    return "\n".join(md)


# ---- driver -------------------------------------------------------------------------------

#: the PNGs this report writes (removed before a run, so none is left from an earlier one)
PNG_PATTERNS = ("fig2_*.png", "fig11_octree.png", "knobs_pareto.png", "scaling_*.png", "continuity.png")
SECTIONS = (("fig2", section_fig2), ("octree", section_octree), ("knobs", section_knobs), ("scaling", section_scaling),
            ("stability", section_stability))


def run(cfg: Config, out_dir: Path | str, sections=None, log=print) -> Path:
    """Regenerate ``out_dir/accuracy.md`` and its PNGs from scratch."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for pattern in PNG_PATTERNS:
        for old in out.glob(pattern):
            old.unlink()
    load_before = describe_load()
    t0 = time.perf_counter()
    parts, took = [], []
    for name, fn in SECTIONS:
        if sections and name not in sections:
            continue
        ts = time.perf_counter()
        parts.append(fn(cfg, out))
        took.append(f"{name} {time.perf_counter() - ts:.0f} s")
        log(f"report: section {name} done in {time.perf_counter() - ts:.1f} s", flush=True)
    total = time.perf_counter() - t0
    load_after = describe_load()
    head = [
        "# PermWeb: accuracy and performance report",
        "",
        "Generated by `make report` (`bench/report.py`): do not edit by hand; every number and plot below was "
        "recomputed in one run.",
        "",
        f"* machine: {describe()}",
        f"* {code_version()} (at the start of the run)",
        f"* load: before the run {load_before}; after it {load_after}. The VM is shared with other developers' "
        "test runs, so parallel speedups are capped by what the second core had free (bench.machine.effective_cores).",
        f"* run: `{cfg.name}` configuration, {total:.0f} s ({', '.join(took)}), {time.strftime('%Y-%m-%d %H:%M %Z')}",
        "* timings: medians over repeated frames after one warm-up frame per configuration; every ratio is against a "
        "baseline measured in the same run, interleaved with it (the machine is shared, so absolute ms are noisy).",
        "* images: renders are premultiplied RGBA over black; errors are on the 0-255 scale of the picture.",
        "",
    ]
    path = out / "accuracy.md"
    path.write_text("\n".join(head + parts))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller run (about a minute)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"))
    ap.add_argument("--sections", nargs="+", choices=[n for n, _ in SECTIONS])
    ns = ap.parse_args(argv)
    cfg = QUICK if ns.quick else FULL
    print(f"# machine: {describe()}")
    path = run(cfg, ns.out, ns.sections)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
