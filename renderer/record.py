"""The record of a render: one :class:`Stage` per pipeline stage, and the :class:`RenderResult`.

Every stage says whether it ran, came from a cache or was skipped, how long it took in
milliseconds (wall clock, :class:`Clock`) and why, so a client can see what a frame cost
and which settings would change it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .view import Geometry


@dataclass
class Stage:
    """One stage's record: ``name`` (gradient, classify, ...), ``status``, wall-clock ``ms``
    and ``why`` it ran, came from a cache or was skipped."""

    name: str
    status: str  # "ran", "cached" or "skipped"
    ms: float = 0.0
    why: str = ""


@dataclass
class RenderResult:
    """One frame: the image, the stage record in pipeline order, the geometry it was
    rendered with and the sample counts; ``info`` holds extras (octree use, bricks)."""

    image: np.ndarray  # float32 [rows, cols, 4], premultiplied RGBA, rows = screen y
    stages: list[Stage]
    geometry: Geometry
    samples: int  # owned (resampled) screen voxels = object voxels of the virtual grid
    visited: int  # screen voxels whose ownership was tested
    grey: bool  # every pixel has r == g == b
    ert: float
    info: dict = field(default_factory=dict)

    @property
    def total_ms(self) -> float:
        return sum(s.ms for s in self.stages)

    def stage(self, name: str) -> Stage:
        return next(s for s in self.stages if s.name == name)

    def stages_header(self) -> str:
        """Compact 'name=status' list for an HTTP header or a log line."""
        return ", ".join(f"{s.name}={s.status}" for s in self.stages)


class Clock:
    """Wall-clock milliseconds of consecutive stages (``time.perf_counter``)."""

    def __init__(self):
        self.t = time.perf_counter()

    def elapsed(self) -> float:
        """Milliseconds since the start or the last :meth:`lap`."""
        return (time.perf_counter() - self.t) * 1e3

    def lap(self) -> float:
        """Milliseconds since the start or the last lap; starts the next lap."""
        now = time.perf_counter()
        ms, self.t = (now - self.t) * 1e3, now
        return ms
