"""Octree empty-space skipping: the seed paper's Table 2 (quality vs speed) and Table 1.

    python bench/bench_octree.py [--frames 3] [--sizes 128 256] [--quick]

Table 2 (measured): the real MRI head (84x128x128 uint8, spacing 1.946 x 2 x 2 mm), the
bone/soft-tissue-like preset ``mri_head``, trilinear, pre- and post-classification, no
shading.  Octree thresholds 0, 1, 5, 10, 50 on the 0-255 opacity scale (a leaf is empty
when its largest opacity is <= threshold / 255), octree forced on; the baseline is the same
scene with the octree off, timed in the same run.  Per threshold:

* RMS error of the image against the no-octree image on the 0-255 picture scale (the
  premultiplied RGB over black, unrounded; pooled over the view angles);
* ms per frame: median over every frame at every view angle after one warm-up frame per
  configuration, configurations interleaved round-robin (bench/common.py); "frame" is the
  whole render() (cached classification and tree + warp + finish), "warp" the
  warp_composite stage alone;
* % of the no-octree frame time, and samples taken (median over the views);
* the tree's build time (median of repeated builds), which the frame time does not
  include: the tree is cached per (volume, TF, step, threshold).

Table 1 (analog): octree (threshold 50, as the paper's Table 1, and threshold 0, which is
exact) vs none on 128^3 and 256^3 Shepp-Logan phantoms, tf "grey", trilinear, pre:
warp ms, octree build ms separately, frame ms and the speedup.

Every configuration renders from its own Volume over the same array (its own caches).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import fmt_table, interleaved, median, pooled_rms, rms255, twin  # noqa: E402
from bench.machine import code_version, describe, describe_load  # noqa: E402
from renderer import octree as octree_mod  # noqa: E402
from renderer.params import RenderParams  # noqa: E402
from renderer.phantoms import shepp_logan  # noqa: E402
from renderer.pipeline import prepare, render  # noqa: E402
from renderer.volume import Volume  # noqa: E402

THRESHOLDS = (0, 1, 5, 10, 50)
#: Views of the head (it faces -y in the data; rx = 90 is the README's frontal view).
HEAD_VIEWS = ((90.0, 0.0, 0.0), (90.0, 0.0, 60.0), (60.0, -30.0, 20.0), (120.0, 40.0, -30.0))
PHANTOM_VIEWS = ((30.0, 20.0, 10.0), (-40.0, 65.0, 120.0), (75.0, -15.0, 200.0))


def build_ms(vol: Volume, params: RenderParams, threshold: float, reps: int = 3) -> tuple[float, float]:
    """(median ms, empty leaf fraction) of building the tree for ``params`` (shading off)."""
    plan = prepare(vol, params.with_(octree="off"))
    pre = params.classification == "pre"
    ms, tree = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        tree = octree_mod.build(plan.data4, threshold, pre, plan.lut, plan.lut_lo, plan.lut_scale,
                                vtab=plan.vtab, vbase=plan.vbase)
        ms.append((time.perf_counter() - t0) * 1e3)
    return median(ms), tree.empty_fraction


def _frame(vol, params, views):
    def fn(k):
        v = views[k % len(views)] if k >= 0 else views[0]
        r = render(vol, params.with_(rx=v[0], ry=v[1], rz=v[2]))
        return r
    return fn


@dataclass
class OctreeTable:
    rows: list[dict]
    frames: int
    views: tuple
    images: dict = field(default_factory=dict)  # (cls, label) -> image at views[0]


def table2(head: Volume, views=HEAD_VIEWS, frames: int = 3, thresholds=THRESHOLDS,
           classifications=("pre", "post"), filt: str = "trilinear", tf: str = "mri_head",
           build_reps: int = 3) -> OctreeTable:
    """The paper's Table 2 on ``head``: every threshold against the octree-off baseline.

    ``frames`` frames per view angle (so frames * len(views) timed frames per setting).
    """
    rows, images = [], {}
    n_frames = frames * len(views)
    for cls in classifications:
        base = RenderParams(filter=filt, classification=cls, tf=tf, octree="off", fit="sphere")
        configs = {"none": _frame(twin(head, "off"), base, views)}
        for th in thresholds:
            configs[th] = _frame(twin(head, f"t{th}"), base.with_(octree="on", octree_threshold=float(th)), views)
        t = interleaved(configs, n_frames)
        ref = {k: t.out["none"][k].image for k in range(len(views))}  # first frame of each view
        base_ms = t.med("none")
        for label in configs:
            outs = t.out[label]
            per_view = [rms255(outs[k].image, ref[k]) for k in range(len(views))]
            b_ms, empty = (float("nan"), float("nan")) if label == "none" else build_ms(head, base, float(label), build_reps)
            rows.append({
                "classification": cls,
                "threshold": label,
                "rms": pooled_rms(per_view),
                "rms_max_view": max(per_view),
                "frame_ms": t.med(label),
                "warp_ms": median(r.stage("warp_composite").ms for r in outs),
                "pct": 100.0 * t.med(label) / base_ms,
                "samples": int(median(r.samples for r in outs[: len(views)])),
                "build_ms": b_ms,
                "empty": empty,
            })
            images[(cls, label)] = outs[0].image
    return OctreeTable(rows, n_frames, tuple(views), images)


def format_table2(t: OctreeTable, md: bool = False) -> str:
    head = ["cls", "threshold", "RMS err (0-255)", "worst view", "frame ms", "warp ms", "% of baseline",
            "samples", "build ms", "empty leaves"]
    rows = []
    for r in t.rows:
        rows.append([r["classification"], "none (baseline)" if r["threshold"] == "none" else str(r["threshold"]),
                     r["rms"], r["rms_max_view"], r["frame_ms"], r["warp_ms"], f"{r['pct']:.0f}%", r["samples"],
                     r["build_ms"], "-" if r["threshold"] == "none" else f"{100 * r['empty']:.0f}%"])
    return fmt_table(head, rows, md)


def table1(sizes=(128, 256), views=PHANTOM_VIEWS, frames: int = 2, thresholds=(50, 0), filt: str = "trilinear",
           tf: str = "grey", build_reps: int = 3) -> OctreeTable:
    """Octree vs none on Shepp-Logan phantoms: warp ms, build ms, frame ms, speedup."""
    rows = []
    n_frames = frames * len(views)
    for n in sizes:
        vol = Volume(shepp_logan(n), name=f"shepp_logan{n}")
        base = RenderParams(filter=filt, classification="pre", tf=tf, octree="off", fit="sphere")
        configs = {"none": _frame(twin(vol, "off"), base, views)}
        for th in thresholds:
            configs[th] = _frame(twin(vol, f"t{th}"), base.with_(octree="on", octree_threshold=float(th)), views)
        t = interleaved(configs, n_frames)
        warp0 = median(r.stage("warp_composite").ms for r in t.out["none"])
        for label in configs:
            outs = t.out[label]
            warp = median(r.stage("warp_composite").ms for r in outs)
            b_ms, empty = (float("nan"), float("nan")) if label == "none" else build_ms(vol, base, float(label), build_reps)
            per_view = [rms255(outs[k].image, t.out["none"][k].image) for k in range(len(views))]
            rows.append({
                "size": n, "threshold": label, "warp_ms": warp,
                "finish_ms": median(r.stage("finish").ms for r in outs),
                "frame_ms": t.med(label), "build_ms": b_ms, "empty": empty,
                "speedup_frame": t.med("none") / t.med(label), "speedup_warp": warp0 / warp,
                "samples": int(median(r.samples for r in outs[: len(views)])),
                "rms": pooled_rms(per_view),
            })
        del t, configs, vol
    return OctreeTable(rows, n_frames, tuple(views))


def format_table1(t: OctreeTable, md: bool = False) -> str:
    head = ["size", "octree", "warp ms", "finish ms", "frame ms", "build ms (once)", "empty leaves",
            "speedup (frame)", "speedup (warp)", "samples", "RMS err (0-255)"]
    rows = []
    for r in t.rows:
        lab = "no" if r["threshold"] == "none" else f"yes, threshold {r['threshold']}"
        rows.append([f"{r['size']}^3", lab, r["warp_ms"], r["finish_ms"], r["frame_ms"], r["build_ms"],
                     "-" if r["threshold"] == "none" else f"{100 * r['empty']:.0f}%",
                     "-" if r["threshold"] == "none" else f"{r['speedup_frame']:.2f}x",
                     "-" if r["threshold"] == "none" else f"{r['speedup_warp']:.2f}x", r["samples"], r["rms"]])
    return fmt_table(head, rows, md)


def main(argv=None) -> int:
    from server.volumes import builtin_head

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=3, help="timed frames per view angle")
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--quick", action="store_true", help="1 frame per view, 2 views, 128^3 only")
    ns = ap.parse_args(argv)
    head_views, ph_views, sizes, frames = HEAD_VIEWS, PHANTOM_VIEWS, ns.sizes, ns.frames
    if ns.quick:
        head_views, ph_views, sizes, frames = HEAD_VIEWS[:2], PHANTOM_VIEWS[:2], [128], 1
    print(f"# machine: {describe()}")
    print(f"# {code_version()}")
    print(f"# before: {describe_load()}")
    head = builtin_head()
    t2 = table2(head, head_views, frames)
    print(f"# Table 2 (measured): MRI head {head.shape} spacing {head.spacing}, tf mri_head, trilinear, no shading;")
    print(f"# octree forced on; {t2.frames} frames per setting ({frames} per view x {len(head_views)} views {list(head_views)}),")
    print("# median after 1 warm-up, settings interleaved; RMS vs the octree-off image of the same view, 0-255 RGB scale")
    print(format_table2(t2), flush=True)
    t1 = table1(sizes, ph_views, max(1, frames - 1))
    print(f"\n# Table 1 (analog): Shepp-Logan, tf grey, trilinear, pre; {t1.frames} frames per setting "
          f"over views {list(ph_views)}; build ms = tree built once per (TF, threshold), not per frame")
    print(format_table1(t1), flush=True)
    print(f"# after: {describe_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
