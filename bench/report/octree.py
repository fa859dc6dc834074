"""Section 2, Table 2 measured (bench/bench_octree.py): octree threshold vs RMS error and
time on the real head; Table 1 analog on Shepp-Logan phantoms; a Fig. 11 analog."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench import bench_octree

from .config import Config
from .plotting import plt, save


def rows(cfg: Config) -> dict:
    head = cfg.head()
    t2 = bench_octree.table2(head, cfg.t2_views, cfg.t2_frames)
    t1 = bench_octree.table1(cfg.t1_sizes, cfg.t1_views, cfg.t1_frames)
    return {"head": head, "t2": t2, "t1": t1}


def plot(data: dict, cfg: Config, out: Path) -> list[str]:
    """The Fig. 11 analog: the images at the first view, and their differences."""
    t2 = data["t2"]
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
    return [save(fig, out, "fig11_octree.png")]


def markdown(data: dict, cfg: Config, pngs: list[str]) -> str:
    head, t2, t1 = data["head"], data["t2"], data["t1"]
    [png] = pngs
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
