"""Section 3: every accuracy knob against a highest-quality reference; one table and a
Pareto plot (the frontier is renderer.quality.pareto's)."""

from __future__ import annotations

from pathlib import Path

from bench.common import fmt_table, interleaved, median, pooled_rms, rms255, to_reference_grid, twin
from renderer import quality
from renderer.params import RenderParams
from renderer.pipeline import render
from renderer.volume import Volume

from .config import Config
from .plotting import matplotlib, plt, save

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



def frontier(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the (ms, error) points on the Pareto frontier (renderer.quality.pareto), by time."""
    return [p.setting["i"] for p in quality.pareto([quality.Point({"i": i}, ms, err) for i, (ms, err) in enumerate(points)])]


def rows(cfg: Config) -> dict:
    head = cfg.head()
    rows = knob_table(head, cfg.knob_views, cfg.knob_frames)
    return {"rows": rows, "front": frontier([(r["ms"], r["rms"]) for r in rows])}


def plot(data: dict, cfg: Config, out: Path) -> list[str]:
    """Error vs time of every knob, the frontier drawn as a step line, and a key."""
    rows, front = data["rows"], data["front"]
    pts = [(r["ms"], r["rms"]) for r in rows]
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
    return [save(fig, out, "knobs_pareto.png")]


def markdown(data: dict, cfg: Config, pngs: list[str]) -> str:
    rows, front = data["rows"], data["front"]
    [png] = pngs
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
