"""Transfer functions: data value -> colour and opacity, as piecewise-linear RGBA maps.

A transfer function is a list of control points ``(value, r, g, b, a)`` in the data's own
units, positions strictly increasing, r g b a in [0, 1], linear in between and constant
beyond the ends.  The renderer evaluates it through a lookup table of ``K`` equally
spaced nodes over the volume's value range (:meth:`TransferFunction.table`), and that
table *is* the classification used by both pre- and post-classification, so the two
orders differ only in what they interpolate.

Opacity is per sample at the reference step (the volume's smallest spacing); when the
step changes (``sampling != 1``) the table's alpha is corrected:
``a' = 1 - (1 - a) ** (step / reference_step)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LUT_SIZE = 4096


@dataclass(frozen=True)
class TransferFunction:
    """Piecewise-linear RGBA map over data values; ``points`` rows are (value, r, g, b, a)."""

    points: tuple[tuple[float, float, float, float, float], ...]
    name: str = "custom"

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 5 or pts.shape[0] < 1:
            raise ValueError("transfer function points must be rows of (value, r, g, b, a), at least one row")
        if not np.isfinite(pts).all():
            raise ValueError("transfer function points must be finite numbers")
        if pts.shape[0] > 1 and not (np.diff(pts[:, 0]) > 0).all():
            raise ValueError("transfer function point positions must be strictly increasing")
        if (pts[:, 1:] < 0).any() or (pts[:, 1:] > 1).any():
            raise ValueError("transfer function colours and opacities must lie in [0, 1]")
        object.__setattr__(self, "points", tuple(tuple(float(x) for x in row) for row in pts))

    @property
    def key(self) -> tuple:
        return (self.name, self.points)

    @property
    def is_grey(self) -> bool:
        return all(r == g == b for _, r, g, b, _ in self.points)

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """Exact evaluation: RGBA (non-associated) for each value, shape values.shape + (4,)."""
        pts = np.asarray(self.points)
        v = np.asarray(values, dtype=np.float64)
        return np.stack([np.interp(v, pts[:, 0], pts[:, c]) for c in range(1, 5)], axis=-1)

    def table(self, vmin: float, vmax: float, step_ratio: float = 1.0, size: int = LUT_SIZE):
        """Lookup table over [vmin, vmax]: returns (lut float32 [K, 4], lo, scale).

        Index of value v is ``(v - lo) * scale``; ``step_ratio`` corrects opacity for the
        sample step relative to the reference step.
        """
        if not vmax > vmin:
            vmax = vmin + 1.0
        nodes = np.linspace(vmin, vmax, size)
        lut = self(nodes)
        if step_ratio != 1.0:
            lut[:, 3] = 1.0 - (1.0 - lut[:, 3]) ** step_ratio
        return lut.astype(np.float32), float(vmin), (size - 1) / (vmax - vmin)


def ramp(lo: float, hi: float, amax: float, vmin: float, vmax: float, name: str = "ramp") -> TransferFunction:
    """Grey ramp: opacity ``clip((v - lo) / (hi - lo), 0, 1) * amax``, colour = normalised value."""
    for n, x in (("lo", lo), ("hi", hi), ("amax", amax)):
        if not math.isfinite(x):
            raise ValueError(f"{n} must be finite, got {x!r}")
    if not hi > lo:
        raise ValueError(f"ramp needs hi > lo, got lo={lo}, hi={hi}")
    if not 0.0 <= amax <= 1.0:
        raise ValueError(f"amax must be in [0, 1], got {amax}")
    if not vmax > vmin:
        vmax = vmin + 1.0
    xs = sorted({vmin, vmax, min(max(lo, vmin), vmax), min(max(hi, vmin), vmax)})

    def at(v: float) -> tuple[float, float, float, float, float]:
        g = (v - vmin) / (vmax - vmin)
        a = min(max((v - lo) / (hi - lo), 0.0), 1.0) * amax
        return (v, g, g, g, a)

    return TransferFunction(tuple(at(v) for v in xs), name=name)


def window_ramp(center: float, width: float, amax: float, vmin: float, vmax: float) -> TransferFunction:
    """Radiologists' window/level: the ramp from center - width/2 to center + width/2."""
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"window width must be > 0, got {width!r}")
    return ramp(center - width / 2.0, center + width / 2.0, amax, vmin, vmax, name=f"window({center:g},{width:g})")


def _strictly_increasing(points, span: float, top: float | None = None):
    """Nudge coinciding control-point positions (percentiles often coincide) apart.

    Forward (later points move up), then, if that pushed points past ``top`` (the data
    maximum), backward from ``top`` (crowded points move down), so values at the maximum
    keep the top points' colour and opacity (a binary mask stays visible).
    """
    out, eps, last = [], max(span, 1.0) * 1e-6, -math.inf
    for v, *rgba in points:
        v = max(v, last + eps)
        out.append([v, *rgba])
        last = v
    if top is not None and span > 0 and out[-1][0] > top:
        nxt = math.inf
        for row in reversed(out):
            row[0] = min(row[0], top, nxt - eps)
            nxt = row[0]
    return tuple(tuple(row) for row in out)


#: Standard CT windows (centre, width) in Hounsfield units, as radiologists set them; use
#: with :func:`window_ramp`.
CT_WINDOWS = {
    "brain": (40.0, 80.0),
    "soft_tissue": (50.0, 400.0),
    "lung": (-600.0, 1500.0),
    "bone": (400.0, 1800.0),
}

# CT presets: fixed control points in Hounsfield units (air -1000, fat about -100, water 0,
# soft tissue 20..80, cancellous bone 300..700, cortical bone > 1000).  Points outside the
# volume's range are harmless: the map is constant beyond its ends.
_CT_POINTS = {
    "ct_bone": (
        (100.0, 0.80, 0.60, 0.45, 0.0),
        (250.0, 0.90, 0.78, 0.62, 0.15),
        (500.0, 0.97, 0.92, 0.82, 0.55),
        (1200.0, 1.00, 0.98, 0.95, 0.85),
        (3000.0, 1.00, 1.00, 1.00, 0.90),
    ),
    # skin at the air/skin boundary, fat yellowish and faint, muscle red, bone bright
    "ct_soft_tissue": (
        (-600.0, 0.85, 0.62, 0.50, 0.0),
        (-300.0, 0.90, 0.68, 0.55, 0.08),
        (-100.0, 0.95, 0.80, 0.60, 0.10),
        (20.0, 0.80, 0.35, 0.30, 0.12),
        (80.0, 0.85, 0.40, 0.35, 0.20),
        (300.0, 0.95, 0.92, 0.85, 0.35),
        (1500.0, 1.00, 1.00, 1.00, 0.50),
    ),
    # a band over aerated lung: parenchyma faint, vessels and airway walls stronger; air
    # and the chest wall (soft tissue and denser) transparent so the lungs can be seen
    "ct_lung": (
        (-950.0, 0.80, 0.55, 0.50, 0.0),
        (-800.0, 0.85, 0.60, 0.55, 0.04),
        (-600.0, 0.90, 0.50, 0.45, 0.15),
        (-400.0, 0.95, 0.40, 0.35, 0.35),
        (-250.0, 0.95, 0.45, 0.40, 0.20),
        (-150.0, 0.90, 0.40, 0.40, 0.0),
    ),
}


def _open_interval(lo: float, hi: float, vmin: float, vmax: float) -> tuple[float, float]:
    """``(lo, hi)`` with ``hi > lo``: coinciding percentiles (e.g. a binary mask, where p75 =
    p99 = vmax) move ``lo`` just below ``hi``, so the values at ``hi`` stay visible."""
    if hi > lo:
        return lo, hi
    return hi - max(vmax - vmin, 1.0) * 1e-6, hi


def preset(name: str, vmin: float, vmax: float, p: dict[str, float]) -> TransferFunction:
    """A named transfer function placed by the volume's range and percentiles ``p``.

    ``p`` maps "p50", "p75", "p90", "p98", "p99" to data values.  The CT presets are in
    Hounsfield units and ignore ``p``; the MRI and generic presets are placed by ``p``
    (MRI intensities have no absolute scale).
    """
    if name == "grey":
        return ramp(*_open_interval(p["p75"], p["p99"], vmin, vmax), 0.25, vmin, vmax, name="grey")
    if name == "mip_like":
        return ramp(*_open_interval(p["p90"], vmax, vmin, vmax), 0.6, vmin, vmax, name="mip_like")
    if name == "mri_head":
        lo, mid, hi = p["p75"], p["p90"], p["p99"]
        pts = (
            (vmin, 0.0, 0.0, 0.0, 0.0),
            (lo, 0.85, 0.55, 0.45, 0.0),
            (mid, 0.95, 0.80, 0.70, 0.12),
            (hi, 1.0, 0.97, 0.92, 0.45),
            (vmax, 1.0, 1.0, 1.0, 0.6),
        )
        return TransferFunction(_strictly_increasing(pts, vmax - vmin, vmax), name="mri_head")
    if name == "mri_brain":
        # A band over mid-to-high intensities (brain parenchyma in T1), transparent below
        # (background, CSF) and fading over the brightest voxels (scalp fat, vessels).
        p75, p90, p98, p99 = p["p75"], p["p90"], p["p98"], p["p99"]
        pts = (
            (vmin, 0.0, 0.0, 0.0, 0.0),
            (p75 + 0.5 * (p90 - p75), 0.80, 0.50, 0.45, 0.0),
            (p90, 0.85, 0.55, 0.50, 0.10),
            (p98, 0.95, 0.80, 0.75, 0.30),
            (p99, 1.00, 0.90, 0.85, 0.30),
            (p99 + 0.25 * (vmax - p99), 1.00, 0.95, 0.92, 0.04),
            (vmax, 1.0, 1.0, 1.0, 0.04),
        )
        return TransferFunction(_strictly_increasing(pts, vmax - vmin, vmax), name="mri_brain")
    if name == "generic":
        # For data of unknown modality: a warm ramp from the 75th percentile up.
        pts = (
            (vmin, 0.0, 0.0, 0.0, 0.0),
            (p["p75"], 0.60, 0.20, 0.10, 0.0),
            (p["p90"], 0.90, 0.50, 0.20, 0.10),
            (p["p99"], 1.00, 0.90, 0.60, 0.35),
            (vmax, 1.0, 1.0, 1.0, 0.5),
        )
        return TransferFunction(_strictly_increasing(pts, vmax - vmin, vmax), name="generic")
    if name in _CT_POINTS:
        return TransferFunction(_CT_POINTS[name], name=name)
    raise KeyError(name)


#: Preset names in the order they are offered.
PRESETS = ("grey", "mri_head", "mip_like", "mri_brain", "ct_bone", "ct_soft_tissue", "ct_lung", "generic")

_BY_MODALITY = {
    "CT": ("ct_bone", "ct_soft_tissue", "ct_lung", "grey", "mip_like"),
    "MRI": ("mri_head", "mri_brain", "grey", "mip_like"),
}
_UNKNOWN = ("generic", "grey", "mip_like")


def presets_for(modality: str | None) -> tuple[str, ...]:
    """The presets that apply to a modality, the most specific first.

    ``CT`` gets the Hounsfield presets, ``MRI`` (or ``MR``) the MRI ones, anything else
    (``unknown``, ``phantom``, PET, ...) the percentile-placed generic ramp.  The grey ramp
    and ``mip_like`` apply to every modality.
    """
    m = (modality or "").strip().upper()
    if m == "MR":
        m = "MRI"
    return _BY_MODALITY.get(m, _UNKNOWN)


def custom(points, name: str = "custom", max_points: int = 256) -> TransferFunction:
    """A user's control points (e.g. from the API), validated with row-numbered messages.

    Each row is (value, r, g, b, a): value a finite number in the data's units, strictly
    increasing from row to row; r, g, b, a in [0, 1].
    """
    try:
        rows = [list(r) for r in points]
    except TypeError:
        raise ValueError("transfer function points must be a list of (value, r, g, b, a) rows") from None
    if not 1 <= len(rows) <= max_points:
        raise ValueError(f"a transfer function needs 1 to {max_points} control points, got {len(rows)}")
    out = []
    for i, r in enumerate(rows):
        if len(r) != 5:
            raise ValueError(f"control point {i} must be (value, r, g, b, a), got {len(r)} numbers")
        try:
            v = [float(x) for x in r]
        except (TypeError, ValueError):
            raise ValueError(f"control point {i} must hold numbers, got {r!r}") from None
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"control point {i} must hold finite numbers, got {r!r}")
        if not all(0.0 <= x <= 1.0 for x in v[1:]):
            raise ValueError(f"control point {i}: r, g, b, a must lie in [0, 1], got {v[1:]}")
        if out and not v[0] > out[-1][0]:
            raise ValueError(
                f"control point {i}: positions must be strictly increasing, got {v[0]:g} after {out[-1][0]:g}"
            )
        out.append(tuple(v))
    return TransferFunction(tuple(out), name=name)
