"""Section 1, Fig. 2 measured: resampling error per ray of zoh, one-pass trilinear and
multipass shears on an analytic sphere and cube at several angles (error maps + table)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.common import fmt_table
from renderer.accuracy import METHODS, measure
from renderer.phantoms import Cube, Sphere
from renderer.view import View

from .config import Config
from .plotting import plt, save

#: Off-centre shapes of tests/renderer/test_accuracy.py (grid-aligned kinks would make
#: trilinear exact on the cube and the comparison a foregone conclusion).
FIG2_OFFSET = np.array([0.23, -0.17, 0.31])


def fig2_shape(name: str, n: int):
    c = tuple((n - 1) / 2.0 + FIG2_OFFSET)
    return Sphere(c, 0.35 * n) if name == "sphere" else Cube(c, 0.25 * n + 0.3)


def rows(cfg: Config) -> dict:
    """The measurements per shape and the table rows."""
    n = cfg.fig2_n
    rows, measured = [], {}
    for shape_name in ("sphere", "cube"):
        shp = fig2_shape(shape_name, n)
        vol = shp.volume((n, n, n))
        accs = [measure(shp, vol, View(*a)) for a in cfg.fig2_angles]
        for a, acc in zip(cfg.fig2_angles, accs):
            for m in METHODS:
                s = acc.stats[m]
                rows.append([shape_name, str(tuple(int(x) if float(x).is_integer() else x for x in a)), m, s["point_rms"],
                             s["point_max"], s["line_rms"], s["line_max"], s["sample_rms"]])
        measured[shape_name] = accs
    return {"n": n, "rows": rows, "accs": measured}


def plot(data: dict, cfg: Config, out: Path) -> list[str]:
    """One error-map figure per shape: rows = methods, columns = views."""
    n, pngs = data["n"], []
    for shape_name, accs in data["accs"].items():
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
        pngs.append(save(fig, out, f"fig2_{shape_name}.png"))
    return pngs


def markdown(data: dict, cfg: Config, pngs: list[str]) -> str:
    n, rows = data["n"], data["rows"]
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
