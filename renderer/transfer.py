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


def _strictly_increasing(points, span: float):
    """Nudge coinciding control-point positions (percentiles often coincide) apart."""
    out, eps, last = [], max(span, 1.0) * 1e-6, -math.inf
    for v, *rgba in points:
        v = max(v, last + eps)
        out.append((v, *rgba))
        last = v
    return tuple(out)


def preset(name: str, vmin: float, vmax: float, p: dict[str, float]) -> TransferFunction:
    """A named transfer function placed by the volume's range and percentiles ``p``.

    ``p`` maps "p50", "p75", "p90", "p98", "p99" to data values.
    """
    if name == "grey":
        return ramp(p["p75"], p["p99"], 0.25, vmin, vmax, name="grey")
    if name == "mip_like":
        return ramp(p["p90"], vmax, 0.6, vmin, vmax, name="mip_like")
    if name == "mri_head":
        lo, mid, hi = p["p75"], p["p90"], p["p99"]
        pts = (
            (vmin, 0.0, 0.0, 0.0, 0.0),
            (lo, 0.85, 0.55, 0.45, 0.0),
            (mid, 0.95, 0.80, 0.70, 0.12),
            (hi, 1.0, 0.97, 0.92, 0.45),
            (vmax, 1.0, 1.0, 1.0, 0.6),
        )
        return TransferFunction(_strictly_increasing(pts, vmax - vmin), name="mri_head")
    raise KeyError(name)


#: Preset names in the order they are offered.
PRESETS = ("grey", "mri_head", "mip_like")
