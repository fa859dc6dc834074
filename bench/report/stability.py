"""Section 5, stability: the hard-case angles on odd/even/degenerate shapes (NaN/min/max,
bijection of the permutation) and continuity across the 90/180 degree switches."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.common import fmt_table, rms255
from renderer.params import RenderParams
from renderer.pipeline import render
from renderer.view import View, make_geometry, permute, unpermute
from renderer.volume import Volume

from .config import Config
from .plotting import plt, save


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



def rows(cfg: Config) -> dict:
    from tests.conftest import SHAPES, SPECIAL_ANGLES

    shapes = cfg.stab_shapes or SHAPES
    angles = cfg.stab_angles or SPECIAL_ANGLES
    srows = stability_rows(shapes, angles)

    vols = {"random 14x15x16": Volume(np.random.default_rng(3).uniform(0, 1, (14, 15, 16)).astype(np.float32))}
    if cfg.cont_head:
        vols["head 84x128x128"] = cfg.head()
    crows = continuity_rows(vols)
    return {"shapes": shapes, "angles": angles, "srows": srows, "crows": crows}


def plot(data: dict, cfg: Config, out: Path) -> list[str]:
    """Continuity: the difference across each switch against a 0.01 degree step."""
    crows = data["crows"]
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
    return [save(fig, out, "continuity.png")]


def markdown(data: dict, cfg: Config, pngs: list[str]) -> str:
    shapes, angles, srows, crows = data["shapes"], data["angles"], data["srows"], data["crows"]
    [png] = pngs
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
