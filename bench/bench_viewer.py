"""The viewer's stream under a dragging user (issue 12): ``make bench-viewer``.

    python bench/bench_viewer.py [--views 100] [--hz 60] [--write-docs]

A real stack (render server with 2 workers + uvicorn) serves the built-in MRI head and a
256^3 Shepp-Logan phantom (uint8).  One WebSocket client on /api/v1/stream plays a drag:
``--views`` views at ``--hz`` (ry +1 degree per view), then stops and, like the page,
asks for the full-quality frame REFINE_MS after the last movement.  Per volume, three
passes in one run, interleaved with nothing else:

  full       every drag view at full quality (the baseline: what the form would cost)
  draft      drafts by the rule (zoh, sampling 0.5, native size), the page's setting
             before a calibration table exists
  draft+cal  drafts from the quality=auto table (budget web.stream.DRAFT_BUDGET_MS),
             after GET /api/v1/quality calibrated the scene (not timed)

Figures: frames/s delivered during the drag (frames that arrived between the first view
and the stop, over that time), input -> frame latency p50 / p95 (send of a view to the
arrival of its frame, frames of the drag), the share of drag views dropped as superseded
(the server's count), and the time from the stop (the last movement) to the refined frame
(including the page's REFINE_MS wait) and from the refine request.  Ratios are against the
full pass of the same run.  The machine is shared: the effective cores are measured
before and after and printed with the table.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import code_version, describe, describe_load  # noqa: E402
from server.testing import running_stack  # noqa: E402
from web.stream import DRAFT_BUDGET_MS, REFINE_MS  # noqa: E402

SCENES = {
    "mri_head": {"volume": "mri_head", "rx": 90, "tf": "mri_head", "shading": True, "size": 256},
    "phantom256": {"volume": "phantom256", "rx": 20, "tf": "grey", "shading": True, "size": 256},
}
DOC = ROOT / "docs" / "performance.md"
SECTION = "## Interactive viewer"


def pct(xs, q):
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


async def drag(url: str, scene: dict, views: int, hz: float, mode: str) -> dict:
    import websockets

    draft = mode != "full"
    sent: dict[int, float] = {}
    arrived: dict[int, tuple[float, dict]] = {}
    async with websockets.connect(url, max_size=2 ** 24) as ws:
        # one full frame first: the scene's PPS (classification, gradients) is cached, as in a session
        await ws.send(json.dumps({**scene, "seq": 0, "calibrate": mode == "draft+cal"}))
        await ws.recv(), await ws.recv()
        base = 0  # drag view i travels as seq base + i
        if mode == "draft+cal":  # until the web tier has fetched the (already calibrated) table
            for base in range(1, 50):
                await ws.send(json.dumps({**scene, "seq": base, "draft": True, "calibrate": True}))
                meta = json.loads(await ws.recv())
                await ws.recv()
                if not meta["setting"].startswith("rule"):
                    break
                await asyncio.sleep(0.1)
        done = asyncio.Event()
        last_seq = views + 1

        async def receive():
            while True:
                meta = json.loads(await ws.recv())
                if meta["type"] != "frame":
                    raise RuntimeError(f"stream answered {meta}")
                await ws.recv()
                i = meta["seq"] - base
                arrived[i] = (time.perf_counter(), meta)
                if i == last_seq:
                    done.set()
                    return

        rx = asyncio.ensure_future(receive())
        period = 1.0 / hz
        t0 = time.perf_counter()
        for i in range(1, views + 1):
            target = t0 + (i - 1) * period
            await asyncio.sleep(max(0.0, target - time.perf_counter()))
            sent[i] = time.perf_counter()
            await ws.send(json.dumps({**scene, "ry": float(i), "seq": base + i, "draft": draft,
                                      "calibrate": mode == "draft+cal"}))
        stop = sent[views]
        await asyncio.sleep(max(0.0, stop + REFINE_MS / 1e3 - time.perf_counter()))
        sent[last_seq] = time.perf_counter()
        await ws.send(json.dumps({**scene, "ry": float(views), "seq": base + last_seq}))
        await asyncio.wait_for(done.wait(), 300)
        await rx
    drag_frames = [(t, m) for s, (t, m) in arrived.items() if 1 <= s <= views and t <= sent[last_seq]]
    lat = [(arrived[s][0] - sent[s]) * 1e3 for s in arrived if 1 <= s <= views]
    span = sent[views] - sent[1]
    refined_t, refined = arrived[last_seq]
    settings = sorted({m["setting"] for _, m in drag_frames})
    return {
        "mode": mode, "fps": len(drag_frames) / span if span > 0 else float("nan"), "frames": len(drag_frames),
        "p50": pct(lat, 50), "p95": pct(lat, 95),
        "dropped": refined["dropped"] / views, "stop_ms": (refined_t - stop) * 1e3,
        "refine_ms": (refined_t - sent[last_seq]) * 1e3, "render_ms": statistics.median(m["render_ms"] for _, m in drag_frames),
        "refined_render_ms": refined["render_ms"], "settings": "; ".join(settings), "refined_quality": refined["quality"],
    }


def calibrate(web_url: str, scene: dict) -> float:
    import httpx

    q = {k: v for k, v in scene.items() if k in ("tf", "shading")}
    t = time.perf_counter()
    r = httpx.get(f"{web_url}/api/v1/quality/{scene['volume']}", params=q, timeout=900)
    r.raise_for_status()
    return time.perf_counter() - t


def table(rows: list[dict]) -> str:
    out = ["| volume | drafts | frames/s | x full | latency p50 ms | p95 ms | dropped | stop -> refined ms | "
           "refine request -> frame ms | drag render ms (median) | draft setting |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['volume']} | {r['mode']} | {r['fps']:.1f} | {r['ratio']:.2f} | {r['p50']:.0f} | {r['p95']:.0f} | "
                   f"{100 * r['dropped']:.0f} % | {r['stop_ms']:.0f} | {r['refine_ms']:.0f} | {r['render_ms']:.1f} | "
                   f"{r['settings']} |")
    return "\n".join(out)


def write_docs(text: str) -> None:
    doc = DOC.read_text()
    block = f"{SECTION}\n\n{text.strip()}\n"
    if SECTION in doc:
        doc = re.sub(rf"{re.escape(SECTION)}\n.*?(?=\n## |\Z)", block.rstrip("\n") + "\n", doc, flags=re.S)
    else:
        doc = doc.rstrip("\n") + "\n\n" + block
    DOC.write_text(doc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--hz", type=float, default=60.0)
    ap.add_argument("--write-docs", action="store_true", help=f"replace the '{SECTION}' section of docs/performance.md")
    args = ap.parse_args()
    from renderer.phantoms import shepp_logan

    load_before = describe_load()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ph = tmp / "phantom256.npy"
        np.save(ph, np.clip(shepp_logan(256) * 255, 0, 255).astype(np.uint8))
        with running_stack(tmp / "stack", ["mri_head", str(ph)], workers=2, queue_length=4) as (_, web):
            url = web.url.replace("http://", "ws://") + "/api/v1/stream"
            for name, scene in SCENES.items():
                cal_s = calibrate(web.url, scene)
                print(f"{name}: calibrated in {cal_s:.1f} s (not part of the figures)", flush=True)
                res = {}
                for mode in ("full", "draft", "draft+cal"):
                    res[mode] = asyncio.run(drag(url, scene, args.views, args.hz, mode))
                    print(f"  {mode}: {res[mode]}", flush=True)
                for mode in ("full", "draft", "draft+cal"):
                    rows.append({"volume": name, **res[mode], "ratio": res[mode]["fps"] / res["full"]["fps"]})
    load_after = describe_load()
    text = (
        f"`make bench-viewer` (bench/bench_viewer.py): one WebSocket client on /api/v1/stream plays a drag of "
        f"{args.views} views at {args.hz:g} Hz (ry +1 degree per view), then stops and asks for the full frame "
        f"{REFINE_MS:g} ms later, as the page does; render server with 2 workers, uvicorn, shaded scenes, 256 px. "
        f"*frames/s* counts frames delivered between the first view and the stop; *x full* is the ratio to the "
        f"full-quality pass of the same run; latency is from sending a view to its frame arriving; *dropped* is "
        f"the share of drag views the server dropped as superseded (never rendered); *stop -> refined* includes "
        f"the page's {REFINE_MS:g} ms wait.  Drafts: *draft* is the rule (zoh, sampling 0.5, native size), "
        f"*draft+cal* the quality=auto table at a {DRAFT_BUDGET_MS:g} ms budget (the scene calibrated beforehand).\n\n"
        f"{table(rows)}\n\n"
        f"Machine: {describe()}.  {code_version()}.  The machine is shared with other sessions: before the run "
        f"{load_before}; after it {load_after}.\n"
    )
    print("\n" + SECTION + "\n\n" + text)
    if args.write_docs:
        write_docs(text)
        print(f"wrote the section to {DOC}")


if __name__ == "__main__":
    main()
