"""Shared helpers of the benchmarks and the accuracy report.

Timing discipline (the machine is shared and noisy): every configuration of a table is
timed in the same run, **interleaved** round-robin (round k renders frame k of every
configuration before frame k + 1 of any), after one warm-up frame per configuration, and
reported as the median of its frames.  Ratios are taken between configurations of the
same run only.  Each configuration renders from its own :class:`renderer.volume.Volume`
sharing the same voxel array (``twin``), so one configuration's derived arrays
(classified volume, octree) never evict another's from the per-volume LRU cache.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from renderer.volume import Volume  # noqa: E402


def twin(vol: Volume, tag: str = "") -> Volume:
    """A Volume over the same voxel array with its own (empty) caches."""
    return Volume(vol.data, vol.spacing, name=vol.name + (f"#{tag}" if tag else ""), modality=vol.modality)


def median(xs) -> float:
    xs = [float(x) for x in xs]
    return statistics.median(xs) if xs else float("nan")


@dataclass
class Timings:
    """Frame times (ms) and whatever each frame returned, per configuration."""

    ms: dict[str, list[float]] = field(default_factory=dict)
    out: dict[str, list[Any]] = field(default_factory=dict)

    def med(self, name: str) -> float:
        return median(self.ms[name])


def interleaved(configs: dict[str, Callable[[int], Any]], frames: int, warmup: int = 1,
                warm_arg: int = -1) -> Timings:
    """Time ``configs[name](k)`` for k = 0 .. frames - 1, round-robin over the configs.

    Each config is first called ``warmup`` times with ``warm_arg`` (untimed).
    """
    t = Timings({n: [] for n in configs}, {n: [] for n in configs})
    for _ in range(warmup):
        for fn in configs.values():
            fn(warm_arg)
    for k in range(frames):
        for name, fn in configs.items():
            t0 = time.perf_counter()
            r = fn(k)
            t.ms[name].append((time.perf_counter() - t0) * 1e3)
            t.out[name].append(r)
    return t


def rms255(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMS difference of two renders on the 0-255 picture scale.

    The picture is the premultiplied RGB shown over black (what the PNG holds, before the
    rounding to 8 bits); the RMS runs over every pixel and the three colour channels.
    """
    d = (np.asarray(a, np.float64)[..., :3] - np.asarray(b, np.float64)[..., :3]) * 255.0
    if mask is not None:
        d = d[mask]
    return float(np.sqrt(np.mean(d * d))) if d.size else 0.0


def pooled_rms(values) -> float:
    """RMS over several images from their per-image RMS (equal pixel counts)."""
    v = np.asarray(list(values), np.float64)
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")


def to_reference_grid(image: np.ndarray, geom, ref_geom) -> np.ndarray:
    """Resample a render onto the pixel grid of a render at another ``sampling``.

    Both canvases are centred on the same screen point: pixel (row, col) of the reference
    is the point ``(col - c_s[0], row - c_s[1]) * h_ref`` about the centre, which on the
    other canvas is pixel ``(p - c_s) * h_ref / h + c_s`` (see
    tests/renderer/test_pipeline.py::test_sampling_refines_the_grid_and_corrects_opacity).
    Bilinear, zero outside (the background is transparent black): renderer.quality.to_grid,
    the same resampling the quality knob's calibration uses.
    """
    from renderer.quality import to_grid

    if geom.image_shape == ref_geom.image_shape and np.allclose(geom.c_s, ref_geom.c_s) and geom.h == ref_geom.h:
        return np.asarray(image)
    return to_grid(image, geom, ref_geom).astype(np.float32)


def fmt_table(headers: list[str], rows: list[list], md: bool = False) -> str:
    """A fixed-width text table (``md=False``) or a GitHub markdown table."""
    cells = [[_cell(v) for v in r] for r in rows]
    if md:
        out = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
        out += ["| " + " | ".join(r) + " |" for r in cells]
        return "\n".join(out)
    w = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    out = ["  ".join(h.rjust(w[i]) for i, h in enumerate(headers))]
    out += ["  ".join(c.rjust(w[i]) for i, c in enumerate(r)) for r in cells]
    return "\n".join(out)


def _cell(v) -> str:
    if isinstance(v, float):
        if v != v:
            return "-"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        if abs(v) >= 0.01 or v == 0:
            return f"{v:.3f}" if abs(v) < 1 else f"{v:.2f}"
        return f"{v:.2e}"
    return str(v)
