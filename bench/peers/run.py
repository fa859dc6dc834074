"""The peer benchmark: PermWeb against VTK's CPU ray caster and VolPack, in the same run.

    python -m bench.peers.run                      # every scene, writes docs/performance.md
    python -m bench.peers.run --scenes sl256 ct    # some rows (sl256 sl128 ct head dense)
    python -m bench.peers.run --quick              # 32^3, two frames: the smoke test's run
    python -m bench.peers.run --service            # plus PermWeb through its service (X-Render-Ms)
    python -m bench.peers.run --from-json F.json   # rewrite the docs section from a saved run
    make bench-peers                               # installs .[bench] and VolPack, runs all (--service)

Per row: the scene is set up in both renderers, each renders warm-up frames (JIT, caches,
VTK's gradients), then frames are timed interleaved A/B (PermWeb, VTK[, VolPack], PermWeb,
VTK ...), and the medians are reported with the ratio PermWeb/VTK and the RMS between the
two images (0-255, RGB premultiplied over black, every pixel).  PermWeb is timed in-process
around ``renderer.render()`` (wall), with its ``warp_composite`` stage beside it; VTK around
``vtkRenderWindow.Render()`` (wall; its mapper's own TimeToDraw is in the JSON).

"First frame after a TF change" rows: before each timed frame both renderers get a new TF
(a slightly different opacity scale, so no cache can answer) and the first frame with it
is timed; PermWeb pays classification (and the octree), VTK its table rebuild.

Every scene block records the effective cores (bench.machine.effective_cores) measured just
before it: the machine is shared, and a number measured on one effective core is not the
same number as one measured on two.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.common import fmt_table, rms255  # noqa: E402
from bench.machine import code_version, describe, effective_cores  # noqa: E402
from bench.peers import scenes  # noqa: E402
from renderer import RenderParams, render  # noqa: E402
from renderer.pipeline import PPS_STAGES  # noqa: E402

BEGIN, END = "<!-- peers:begin -->", "<!-- peers:end -->"
DOCS = ROOT / "docs" / "performance.md"
_tf_edits = itertools.count(1)


def _med(xs) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def permweb_params(row: scenes.Row, tf) -> RenderParams:
    return RenderParams(*row.view, fit="sphere", mode=row.mode, filter="trilinear", classification=row.classification, tf=tf,
                        shading=row.shading, ert=scenes.ERT, **scenes.SHADING)


def vtk_tf(row: scenes.Row, vol, tf):
    if row.mode == "mip":
        st = vol.stats
        return scenes.mip_tf(st["vmin"], st["vmax"])
    return tf


def _stage_note(res) -> str:
    """Which PPS stages ran (not cached/skipped) in a PermWeb frame, with their ms."""
    parts = [f"{s.name} {s.ms:.0f}" for s in res.stages
             if s.status == "ran" and s.name in PPS_STAGES and s.ms >= 0.5]
    return ", ".join(parts)


def run_row(row: scenes.Row, vol, peer, frames: int, warmup: int, volpack_ok: bool, log, service=None) -> dict:
    base_tf = scenes.volume_tf(vol, row.tf)
    p = permweb_params(row, base_tf)
    peer.set_mode(row.mode)
    peer.set_shading(row.shading and row.mode == "composite", **scenes.SHADING)
    peer.set_tf(vtk_tf(row, vol, base_tf))
    res = None
    for _ in range(warmup):  # JIT, gradients, classified volume, octree; VTK's gradients and tables
        res = render(vol, p)
        peer.set_view(res.geometry)
        peer.render()
        if service is not None:
            service.render(p)
    if res is None:
        res = render(vol, p)
        peer.set_view(res.geometry)
    pw_ms, pw_warp, vtk_ms, vtk_draw, notes, svc_ms, svc_wall = [], [], [], [], [], [], []
    for _ in range(frames):
        if row.tf_change:
            tf = scenes.tf_variant(base_tf, next(_tf_edits))
            pk = p.with_(tf=tf)
            t = time.perf_counter()
            res = render(vol, pk)
            pw_ms.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            peer.set_tf(vtk_tf(row, vol, tf))
            peer.render()
            vtk_ms.append((time.perf_counter() - t) * 1e3)
            if service is not None:
                a, b = service.render(pk)
                svc_ms.append(a)
                svc_wall.append(b)
        else:
            t = time.perf_counter()
            res = render(vol, p)
            pw_ms.append((time.perf_counter() - t) * 1e3)
            vtk_ms.append(peer.render())
            if service is not None:
                a, b = service.render(p)
                svc_ms.append(a)
                svc_wall.append(b)
        pw_warp.append(res.stage("warp_composite").ms)
        vtk_draw.append(peer.ray_cast_ms)
        notes.append(_stage_note(res))
    img_vtk = peer.image()
    out = {
        "scene": row.scene, "volume": row.volume, "shape_zyx": list(vol.shape), "label": row.label,
        "kind": row.kind, "mode": row.mode, "shading": row.shading, "classification": row.classification,
        "tf": row.tf, "view": list(row.view), "tf_change": row.tf_change,
        "image": list(res.image.shape[:2]), "frames": frames,
        "permweb_ms": _med(pw_ms), "permweb_warp_ms": _med(pw_warp), "vtk_ms": _med(vtk_ms),
        "vtk_raycast_ms": _med(vtk_draw), "permweb_all_ms": pw_ms, "vtk_all_ms": vtk_ms,
        "ratio": _med(pw_ms) / _med(vtk_ms), "rms": rms255(res.image, img_vtk),
        "permweb_samples": int(res.samples), "permweb_stages": notes[-1] if notes else "",
        "octree_used": bool(res.info.get("octree_used")),
    }
    if service is not None:
        out["service_render_ms"] = _med(svc_ms)
        out["service_http_ms"] = _med(svc_wall)
    if row.volpack and volpack_ok and not row.tf_change and row.mode == "composite":
        out.update(run_volpack(row, vol, res.geometry, frames, log))
    return out


def run_volpack(row, vol, geom, frames: int, log) -> dict:
    """VolPack on the same volume, TF, ERT and image size: raw+octree and preclassified,
    interleaved with each other (its own process; single-threaded)."""
    from bench.peers.volpack_peer import Unavailable, VolPackPeer

    try:
        tf = scenes.volume_tf(vol, row.tf)
        with VolPackPeer(vol.data, geom.R, geom.image_shape[0], shaded=row.shading, tf=tf, ert=scenes.ERT) as vp:
            for _ in range(2):
                vp.render("raw")
                vp.render("cls")
            raw, cls = [], []
            for _ in range(frames):
                raw.append(vp.render("raw"))
                cls.append(vp.render("cls"))
            return {"volpack_raw_octree_ms": _med(raw), "volpack_classified_ms": _med(cls),
                    "volpack_classify_ms": vp.classify_ms, "volpack_octree_build_ms": vp.octree_ms}
    except Unavailable as e:
        log(f"  VolPack: {e}")
        return {"volpack_error": str(e)}


def thread_scaling(vol, frames: int, log) -> dict:
    """The same PermWeb frame with numba.set_num_threads(1) and (2), interleaved; VTK's
    mapper with 1 and 2 threads beside it."""
    import numba

    from bench.peers.vtk_peer import VtkPeer

    row = scenes.Row("threads", vol.name, "composite")
    tf = scenes.volume_tf(vol, "ramp")
    p = permweb_params(row, tf)
    peers = {n: VtkPeer(vol.data, vol.spacing, threads=n) for n in (1, 2)}
    n0 = numba.get_num_threads()
    res = render(vol, p)
    for pr in peers.values():
        pr.set_tf(tf)
        pr.set_view(res.geometry)
        pr.render()
    t = {("pw", 1): [], ("pw", 2): [], ("vtk", 1): [], ("vtk", 2): []}
    w = {1: [], 2: []}
    try:
        for n in (1, 2):  # warm-up with each thread count
            numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
            render(vol, p)
        for _ in range(frames):
            for n in (1, 2):
                numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
                s = time.perf_counter()
                r = render(vol, p)
                t[("pw", n)].append((time.perf_counter() - s) * 1e3)
                w[n].append(r.stage("warp_composite").ms)
                t[("vtk", n)].append(peers[n].render())
    finally:
        numba.set_num_threads(n0)
    out = {"volume": vol.name, "frames": frames,
           "permweb_1_ms": _med(t[("pw", 1)]), "permweb_2_ms": _med(t[("pw", 2)]),
           "permweb_warp_1_ms": _med(w[1]), "permweb_warp_2_ms": _med(w[2]),
           "vtk_1_ms": _med(t[("vtk", 1)]), "vtk_2_ms": _med(t[("vtk", 2)])}
    out["permweb_speedup"] = out["permweb_1_ms"] / out["permweb_2_ms"]
    out["permweb_warp_speedup"] = out["permweb_warp_1_ms"] / out["permweb_warp_2_ms"]
    out["vtk_speedup"] = out["vtk_1_ms"] / out["vtk_2_ms"]
    return out


def measure_threads(quick: bool, frames: int, log) -> dict:
    tname = "tiny32" if quick else "shepp_logan256"
    eff = effective_cores()
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    threads = thread_scaling(scenes.volume(tname), max(frames, 2 if quick else 9), log)
    threads.update(effective_cores=eff, effective_cores_after=effective_cores(), when=when)
    log(f"# threads ({tname}): PermWeb 1->2 threads {threads['permweb_speedup']:.2f}x "
        f"(warp {threads['permweb_warp_speedup']:.2f}x), VTK {threads['vtk_speedup']:.2f}x; "
        f"effective cores {eff:.2f} before, {threads['effective_cores_after']:.2f} after")
    return threads


# --------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------

HEAD = ["scene", "volume", "row", "image", "PermWeb ms", "warp ms", "service X-Render-Ms", "VTK ms", "PermWeb/VTK",
        "VolPack raw+octree ms", "VolPack preclassified ms", "RMS (0-255)", "eff. cores", "PermWeb PPS that ran"]


def table_rows(rows: list[dict]) -> list[list]:
    out = []
    for r in rows:
        shape = "x".join(str(s) for s in r["shape_zyx"][::-1])
        out.append([r["scene"], f"{r['volume']} {shape}", r["kind"] + ("" if r["mode"] == "mip" else f", tf {r['tf']}"),
                    f"{r['image'][1]}x{r['image'][0]}", r["permweb_ms"], r["permweb_warp_ms"],
                    r.get("service_render_ms", float("nan")), r["vtk_ms"],
                    r["ratio"], r.get("volpack_raw_octree_ms", float("nan")),
                    r.get("volpack_classified_ms", float("nan")), r["rms"], r["effective_cores"],
                    r["permweb_stages"] or "-"])
    return out


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [
        BEGIN,
        "## Peer benchmark: PermWeb, VTK, VolPack in the same run",
        "",
        "Written by `make bench-peers` (`python -m bench.peers.run`); do not edit by hand between the markers.",
        "",
        f"* Machine: {m['describe']}",
        f"* {m['code']}; VTK {m['vtk']} (vtkFixedPointVolumeRayCastMapper, 2 threads, offscreen); "
        f"VolPack {m['volpack']}",
        f"* Run started {m['when']}, {m['argv']}; {result['frames']} timed frames per row "
        f"({result['tf_frames']} for TF-change rows) after {result['warmup']} warm-up frames, interleaved "
        "PermWeb / VTK; medians.  Effective cores measured before each scene block.",
        "",
        fmt_table(HEAD, table_rows(result["rows"]), md=True),
        "",
    ]
    ts = result.get("threads")
    if ts:
        lines += [
            f"Thread scaling ({ts['volume']}, composite unshaded, ramp, trilinear, view {list(scenes.DEFAULT_VIEW)}; "
            f"{ts['frames']} frames per setting, interleaved; "
            + (f"measured {ts['when']}, " if ts.get("when") else "")
            + f"effective cores {ts['effective_cores']:.2f} before"
            + (f", {ts['effective_cores_after']:.2f} after" if "effective_cores_after" in ts else "") + "):",
            "",
            fmt_table(["renderer", "1 thread ms", "2 threads ms", "speedup"], [
                ["PermWeb render()", ts["permweb_1_ms"], ts["permweb_2_ms"], ts["permweb_speedup"]],
                ["PermWeb warp_composite", ts["permweb_warp_1_ms"], ts["permweb_warp_2_ms"], ts["permweb_warp_speedup"]],
                ["VTK Render()", ts["vtk_1_ms"], ts["vtk_2_ms"], ts["vtk_speedup"]],
            ], md=True),
            "",
        ]
        for e in result.get("threads_earlier", []):
            lines.append(f"* Measured before that ({e.get('when', 'in the benchmark run')}, effective cores "
                         f"{e['effective_cores']:.2f}, {e['frames']} frames): PermWeb {e['permweb_speedup']:.2f}x "
                         f"(warp {e['permweb_warp_speedup']:.2f}x), VTK {e['vtk_speedup']:.2f}x.  A speedup measured "
                         "while the other core is busy says little about the code.")
        if result.get("threads_earlier"):
            lines.append("")
    vp_notes = [r for r in result["rows"] if "volpack_classify_ms" in r]
    for r in vp_notes:
        lines.append(f"* VolPack on {r['volume']} ({r['kind']}): classification into the run-length volume "
                     f"{r['volpack_classify_ms']:.0f} ms, min-max octree build {r['volpack_octree_build_ms']:.0f} ms "
                     "(its cost of a TF change, preclassified / raw).")
    if result.get("volpack_error"):
        lines.append(f"* VolPack did not run: {result['volpack_error']}")
    lines += ["", NOTES, END]
    return "\n".join(lines) + "\n"


NOTES = """How to read it:
* **Scenes** (bench/peers/scenes.py): sl256 / sl128 = the Shepp-Logan phantom as uint8
  (rint(255 v)); ct = a synthetic CT-like torso, 512 x 512 x 250 uint8, 1 mm isotropic (air,
  skin/fat, soft tissue, lungs, spine, ribs, sternum, contrast-filled aorta, patient table,
  noise sigma 15 HU, windowed -150..1350 HU to 0..255); head = the built-in MRI head
  (128 x 128 x 84, spacing 2 x 2 x 1.946) with the mri_head preset; dense = Shepp-Logan 256^3
  with every voxel semi-opaque (opacity 0.003-0.006, so no ray reaches the ERT and nothing
  can be skipped).  The ramp TF: grey v/255, opacity 0 at 12.75 rising linearly to 0.2 at
  255.  View (30, 20, 10) degrees, the head (90, 20, 0).
* **PermWeb ms** is the wall time of `renderer.render()` in-process (all stages that ran);
  **warp ms** its `warp_composite` stage.  **VTK ms** is the wall time of
  `vtkRenderWindow.Render()`.  The ratio is PermWeb / VTK (below 1: PermWeb faster).
* **service X-Render-Ms** (only with `--service`): the same scene through `POST /api/v1/render`
  (custom TF points, PNG, native size) to a render server with one worker; the header's
  renderer time, interleaved with the other two.  The JSON also holds the HTTP wall time.
* **RMS** compares the two images of the row (premultiplied RGB over black, 0-255, every
  pixel of PermWeb's screen box), so both are known to show the same picture.  Both render
  one pixel per (smallest-spacing) voxel, the same view, TF, opacity per unit length
  (ScalarOpacityUnitDistance = SampleDistance = one voxel), trilinear, the same Phong
  coefficients with a white headlight.  Known differences that the RMS includes:
  early termination (PermWeb 0.95; VTK's fixed-point compositor stops at remaining opacity
  < 0xff/0x8000, alpha >= 0.992, and has no setting); sample positions (PermWeb's screen
  voxel grid vs VTK's rays from the box entry), which shows on thin shells such as the
  Shepp-Logan skull; VTK interpolates the scalar then classifies (post-classification)
  in every row, so PermWeb's pre-classified rows differ by that too; shading where the
  gradient vanishes (PermWeb ka + kd, VTK ka only: its ZeroNormalDiffuseIntensity is 0 and
  the fixed-point mapper does not expose its shader) and VTK's quantised normals.
  That last one is why the shaded Shepp-Logan rows have a large RMS: the phantom's skull is
  a shell of constant 255, several voxels thick at 128^3 and 256^3, whose inside has no
  gradient.  Checked once (2026-12-15, 128^3, shaded post): RMS 11.8 as it is, 5.0 after
  adding Gaussian noise of 2.5 grey levels so that no gradient vanishes.  The CT (noisy
  like a real one) and the head show shaded RMS of 1.4-4.6.
* **Smoke test** (`tests/bench/test_peers.py`, 32^3, tolerances stated before measuring:
  unshaded and MIP RMS <= 3, shaded <= 10).  Measured 2026-12-15 on a smooth sphere:
  unshaded 2.17, MIP 3.65, shaded 12.9 (27.7 while VTK's automatic headlight, whose ambient
  colour is black, was used); MIP failed on the silhouette edge and shaded on VTK's ka-only
  zero-gradient shading, so those two cases moved to a Gaussian blob: unshaded 0.86, MIP
  1.53, shaded 0.59 (sphere unshaded stays the unshaded case).
* **VolPack** (shear-warp, single-threaded, no MIP; its own normals and shading table)
  renders the same volume, TF (tabulated per uint8 value), ERT 0.95 and image size from its own process; its image
  is not aligned to PermWeb's, so it has no RMS.  raw+octree = `vpRenderRawVolume` with a
  min-max octree (base node 4, range 4); preclassified = `vpRenderClassifiedVolume` on the
  run-length volume of `vpClassifyVolume`.  Voxels under 1/255 opacity are transparent.
  VolPack has no voxel spacing: it renders the (near-isotropic) head as cubic voxels.
* **First frame after a TF change**: before each timed frame both renderers get a new TF
  (opacity scaled by a factor just below 1, so nothing is cached) and the first frame with
  it is timed.  "PermWeb PPS that ran" lists the pre-processing stages PermWeb ran in that
  frame (ms), e.g. classify/octree after a TF change, shade in every pre-shaded frame.
* The machine is shared by several engineers: **eff. cores** is how many of the 2 cores a
  pair of spinning processes got just before the block (bench.machine.effective_cores).
"""


def write_docs(path: Path, section: str) -> None:
    text = path.read_text() if path.exists() else "# Performance\n\n"
    if BEGIN in text and END in text:
        a = text.index(BEGIN)
        b = text.index(END) + len(END)
        rest = text[b:]
        if rest.startswith("\n"):
            rest = rest[1:]
        text = text[:a] + section + rest
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="32^3 volume, 2 frames: a smoke run")
    ap.add_argument("--scenes", nargs="+", help=f"rows to run: {' '.join(scenes.SCENES)} (quick: tiny)")
    ap.add_argument("--frames", type=int, default=None, help="timed frames per row (default 5, quick 2)")
    ap.add_argument("--tf-frames", type=int, default=None, help="timed frames per TF-change row (default 3)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--no-volpack", action="store_true")
    ap.add_argument("--no-threads", action="store_true", help="skip the thread-scaling measurement")
    ap.add_argument("--service", action="store_true",
                    help="also time PermWeb through its service (X-Render-Ms; one stack per volume, 1 worker)")
    ap.add_argument("--json", type=Path, default=ROOT / "out" / "bench_peers.json")
    ap.add_argument("--docs", type=Path, default=None,
                    help="markdown file whose peers section is (re)written (default docs/performance.md; "
                         "--quick writes none unless given)")
    ap.add_argument("--no-docs", action="store_true")
    ap.add_argument("--from-json", type=Path, help="measure nothing: rewrite the docs section from a saved run")
    ap.add_argument("--threads-only", action="store_true",
                    help="with --from-json: measure the thread scaling again and put it into that saved run")
    ns = ap.parse_args(argv)
    if ns.from_json:
        docs = ns.docs or DOCS
        saved = json.loads(ns.from_json.read_text())
        if ns.threads_only:  # a new thread-scaling block (e.g. at a quieter moment) into the saved run
            if saved.get("threads"):
                saved.setdefault("threads_earlier", []).append(saved["threads"])
            saved["threads"] = measure_threads(False, ns.frames or 9, print)
            ns.from_json.write_text(json.dumps(saved, indent=1))
        write_docs(docs, markdown(saved))
        print(f"# wrote the peers section of {docs} from {ns.from_json}")
        return 0
    frames = ns.frames or (2 if ns.quick else 5)
    tf_frames = ns.tf_frames or min(frames, 3)
    rows_def = scenes.select(ns.scenes, ns.quick)

    def log(msg: str) -> None:
        print(msg, flush=True)

    from bench.peers import vtk_peer
    from bench.peers.vtk_peer import VtkPeer

    volpack_error = ""
    volpack_version = "not run"
    if not ns.no_volpack and any(r.volpack for r in rows_def):
        import tempfile

        from bench.peers import volpack_peer

        try:
            with tempfile.TemporaryDirectory() as d:
                volpack_peer.build(Path(d))
            volpack_version = _deb_version("libvolpack1")
        except volpack_peer.Unavailable as e:
            volpack_error = str(e)
            log(f"# VolPack unavailable: {e}")

    machine = {"describe": describe(), "code": code_version(), "vtk": vtk_peer.version(), "volpack": volpack_version,
               "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "argv": "bench.peers.run " + (" ".join(argv if argv is not None else sys.argv[1:]) or "(every scene)")}
    log(f"# machine: {machine['describe']}")
    log(f"# {machine['code']}; VTK {machine['vtk']}; VolPack {volpack_version}")
    results = []
    for (scene, vname), group in itertools.groupby(rows_def, key=lambda r: (r.scene, r.volume)):
        group = list(group)
        eff = effective_cores()
        t0 = time.perf_counter()
        vol = scenes.volume(vname)
        log(f"# scene {scene}: {vname} {vol.shape[::-1]} built in {time.perf_counter() - t0:.1f} s; "
            f"effective cores {eff:.2f}")
        peer = VtkPeer(vol.data, vol.spacing, threads=2)
        service = None
        if ns.service:
            from bench.peers.service_peer import ServicePeer

            t0 = time.perf_counter()
            service = ServicePeer(vol, builtin=vname == "mri_head")
            log(f"  service up (1 worker, warmed up) in {time.perf_counter() - t0:.0f} s")
        for row in group:
            r = run_row(row, vol, peer, tf_frames if row.tf_change else frames, ns.warmup,
                        not ns.no_volpack and not volpack_error, log, service)
            r["effective_cores"] = eff
            results.append(r)
            vp = (f", VolPack raw+octree {r['volpack_raw_octree_ms']:.1f} / preclassified "
                  f"{r['volpack_classified_ms']:.1f} ms" if "volpack_raw_octree_ms" in r else "")
            svc = f"  service {r['service_render_ms']:.1f} ms" if "service_render_ms" in r else ""
            log(f"  {row.kind:<48} PermWeb {r['permweb_ms']:8.1f} ms (warp {r['permweb_warp_ms']:7.1f}){svc}  "
                f"VTK {r['vtk_ms']:8.1f} ms  ratio {r['ratio']:5.2f}  RMS {r['rms']:5.2f}{vp}")
        del peer
        if service is not None:
            service.close()
    threads = None if ns.no_threads else measure_threads(ns.quick, frames, log)
    log("")
    log(fmt_table(HEAD, table_rows(results)))
    result = {"machine": machine, "frames": frames, "tf_frames": tf_frames, "warmup": ns.warmup,
              "rows": results, "threads": threads, "volpack_error": volpack_error}
    ns.json.parent.mkdir(parents=True, exist_ok=True)
    ns.json.write_text(json.dumps(result, indent=1))
    log(f"# wrote {ns.json}")
    docs = ns.docs or (None if ns.quick else DOCS)
    if docs is not None and not ns.no_docs:
        write_docs(docs, markdown(result))
        log(f"# wrote the peers section of {docs}")
    return 0


def _deb_version(pkg: str) -> str:
    import subprocess

    try:
        r = subprocess.run(["dpkg-query", "-W", "-f=${Version}", pkg], capture_output=True, text=True, timeout=10)
        return f"{pkg} {r.stdout.strip()}" if r.returncode == 0 and r.stdout.strip() else pkg
    except (OSError, subprocess.SubprocessError):
        return pkg


if __name__ == "__main__":
    sys.exit(main())
