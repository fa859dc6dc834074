"""What accuracy costs in time, as a knob: calibrate settings, keep the Pareto frontier,
pick the most accurate one that fits a frame-time budget.

A *setting* is a set of RenderParams overrides (filter, classification, sampling, early
ray termination, octree threshold).  :func:`calibrate` renders each candidate on a volume
at a few view angles, measures its median time on this machine and its RMS error against
the most accurate candidate (trilinear, post-classification, sampling 2, exact), and keeps
the settings no other setting beats on both error and time (the frontier).
:func:`choose` then returns the lowest-error frontier setting whose predicted time fits the
budget; a larger budget can only admit more settings, so the choice never gets less
accurate as the budget grows.  A budget below the fastest setting gets the fastest one,
flagged as not fitting.

Images of different sampling live on different screen grids; errors are measured on the
reference's pixel grid by bilinear interpolation through the geometry (:func:`on_grid`).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from .params import RenderParams
from .pipeline import render as _render
from .record import RenderResult
from .volume import Volume

#: Candidate settings, roughly from fastest to most accurate.
CANDIDATES: tuple[dict, ...] = (
    dict(filter="zoh", classification="pre", sampling=0.5, ert=0.95, octree_threshold=10),
    dict(filter="zoh", classification="pre", sampling=1.0, ert=0.95, octree_threshold=5),
    dict(filter="trilinear", classification="pre", sampling=0.5, ert=0.95, octree_threshold=0),
    dict(filter="trilinear", classification="pre", sampling=1.0, ert=0.95, octree_threshold=5),
    dict(filter="trilinear", classification="pre", sampling=1.0, ert=0.99, octree_threshold=0),
    dict(filter="trilinear", classification="pre", sampling=1.0, ert=1.0, octree_threshold=0),
    dict(filter="trilinear", classification="post", sampling=1.0, ert=0.99, octree_threshold=0),
    dict(filter="trilinear", classification="post", sampling=1.0, ert=1.0, octree_threshold=0),
    dict(filter="trilinear", classification="post", sampling=1.5, ert=1.0, octree_threshold=0),
    dict(filter="trilinear", classification="post", sampling=2.0, ert=1.0, octree_threshold=0),
)
REFERENCE = dict(filter="trilinear", classification="post", sampling=2.0, ert=1.0, octree_threshold=0)
KNOBS = tuple(REFERENCE)


def label(setting: dict) -> str:
    return ",".join(f"{k}={setting[k]:g}" if isinstance(setting[k], float) else f"{k}={setting[k]}" for k in KNOBS)


def on_grid(res: RenderResult, ref: RenderResult) -> np.ndarray:
    """``res.image`` resampled (bilinear) at the screen positions of ``ref``'s pixels."""
    return to_grid(res.image, res.geometry, ref.geometry)


def to_grid(image: np.ndarray, g, gr) -> np.ndarray:
    """``image`` (rendered with geometry ``g``) resampled bilinearly, zero outside, at the
    screen positions of the pixels of geometry ``gr``; float64 [rows, cols, C]."""
    k = gr.h / g.h  # one reference pixel in result pixels (h = mm per screen voxel)
    rows, cols = np.mgrid[0 : gr.image_shape[0], 0 : gr.image_shape[1]].astype(np.float64)
    r = (rows - gr.c_s[1]) * k + g.c_s[1]
    c = (cols - gr.c_s[0]) * k + g.c_s[0]
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    r0 = np.floor(r).astype(int)
    c0 = np.floor(c).astype(int)
    fr, fc = (r - r0)[..., None], (c - c0)[..., None]

    def at(rr, cc):
        ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        out = np.zeros(rr.shape + (img.shape[2],))
        out[ok] = img[rr[ok], cc[ok]]
        return out

    return (at(r0, c0) * (1 - fr) * (1 - fc) + at(r0, c0 + 1) * (1 - fr) * fc
            + at(r0 + 1, c0) * fr * (1 - fc) + at(r0 + 1, c0 + 1) * fr * fc)


def rms(res: RenderResult, ref: RenderResult) -> float:
    """RMS difference of premultiplied RGBA on the reference grid (0..1 scale)."""
    return float(np.sqrt(np.mean((on_grid(res, ref) - ref.image.astype(np.float64)) ** 2)))


@dataclass
class Point:
    setting: dict
    ms: float
    error: float
    frontier: bool = False

    @property
    def label(self) -> str:
        return label(self.setting)


@dataclass
class Calibration:
    volume: str
    points: list[Point]
    angles: tuple
    machine_note: str = ""
    frontier: list[Point] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.frontier = pareto(self.points)


def pareto(points: list[Point]) -> list[Point]:
    """Points no other point beats on both time and error, sorted by time."""
    front = []
    for p in sorted(points, key=lambda q: (q.ms, q.error)):
        if not front or p.error < front[-1].error:
            front.append(p)
    for p in points:
        p.frontier = p in front
    return front


def calibrate(volume: Volume, base: RenderParams, angles=((20.0, -30.0, 10.0), (70.0, 15.0, -40.0)),
              frames: int = 3, candidates=CANDIDATES, render_fn=None) -> Calibration:
    """Time and error of each candidate on ``volume`` with ``base``'s scene (mode, TF, shading).

    ``render_fn(volume, params) -> RenderResult`` renders (default: this process's
    :func:`render`; a cluster passes its own so the table times the cluster)."""
    render = _render if render_fn is None else render_fn
    points = []
    refs = {a: render(volume, base.with_(rx=a[0], ry=a[1], rz=a[2], octree="auto", **REFERENCE)) for a in angles}
    for setting in candidates:
        times, errs = [], []
        for a in angles:
            p = base.with_(rx=a[0], ry=a[1], rz=a[2], octree="auto", **setting)
            render(volume, p)  # warm: JIT, caches (classification, octree)
            runs = []
            for _ in range(frames):
                t = time.perf_counter()
                res = render(volume, p)
                runs.append((time.perf_counter() - t) * 1e3)
            times.append(statistics.median(runs))
            errs.append(rms(res, refs[a]))
        points.append(Point(dict(setting), statistics.median(times), float(np.mean(errs))))
    return Calibration(volume.name, points, tuple(angles))


@dataclass(frozen=True)
class Choice:
    setting: dict
    predicted_ms: float
    error: float
    fits: bool

    @property
    def label(self) -> str:
        return label(self.setting)


def choose(cal: Calibration, budget_ms: float) -> Choice:
    """Lowest-error frontier setting predicted to fit ``budget_ms``; else the fastest."""
    if not (budget_ms > 0):
        raise ValueError(f"budget_ms must be > 0, got {budget_ms!r}")
    fitting = [p for p in cal.frontier if p.ms <= budget_ms]
    if fitting:
        best = min(fitting, key=lambda p: p.error)
        return Choice(best.setting, best.ms, best.error, True)
    fastest = cal.frontier[0]
    return Choice(fastest.setting, fastest.ms, fastest.error, False)
