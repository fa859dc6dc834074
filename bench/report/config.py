"""How large a report run is: the full run (make report), --quick, and the tiny smoke-test run."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from bench import bench_octree
from renderer.volume import Volume


def head_full() -> Volume:
    from server.volumes import builtin_head

    return builtin_head()


def head_small() -> Volume:
    """The real head subsampled by 4 per axis (21x32x32), for smoke tests."""
    h = head_full()
    return Volume(np.ascontiguousarray(h.data[::4, ::4, ::4]), tuple(4 * s for s in h.spacing), name="mri_head_small",
                  modality="MRI")


@dataclass
class Config:
    name: str
    fig2_n: int = 64
    fig2_angles: tuple = ((30.0, 0.0, 0.0), (0.0, 0.0, 30.0), (20.0, 35.0, 50.0), (100.0, -45.0, 170.0))
    head: Callable[[], Volume] = head_full
    t2_views: tuple = bench_octree.HEAD_VIEWS
    t2_frames: int = 3  # per view
    t1_sizes: tuple = (128, 256)
    t1_views: tuple = bench_octree.PHANTOM_VIEWS
    t1_frames: int = 2  # per view
    knob_views: tuple = ((90.0, 0.0, 0.0), (60.0, -30.0, 20.0), (120.0, 40.0, -30.0))
    knob_frames: int = 2  # per view
    mimd_sizes: tuple = (32, 64, 128, 256)
    mimd_filters: tuple = ("zoh", "trilinear")
    mimd_workers: tuple = (1, 2, 4)
    mimd_frames: dict | int = field(default_factory=lambda: {32: 7, 64: 5, 128: 4, 256: 3})
    spread_frames: int = 4
    stab_shapes: tuple | None = None  # None: tests.conftest.SHAPES
    stab_angles: tuple | None = None  # None: tests.conftest.SPECIAL_ANGLES
    cont_head: bool = True


FULL = Config("full")
QUICK = Config(
    "quick", fig2_n=32, fig2_angles=((30.0, 0.0, 0.0), (20.0, 35.0, 50.0)), t2_views=bench_octree.HEAD_VIEWS[:2],
    t2_frames=1, t1_sizes=(128,), t1_views=bench_octree.PHANTOM_VIEWS[:2], t1_frames=1,
    knob_views=((90.0, 0.0, 0.0),), knob_frames=2, mimd_sizes=(32, 64, 128), mimd_frames=3, spread_frames=2,
)


def tiny() -> Config:
    """Smallest inputs that still exercise every section (tests/bench/test_report_quick.py)."""
    return Config(
        "tiny", fig2_n=16, fig2_angles=((30.0, 0.0, 0.0), (20.0, 35.0, 50.0)), head=head_small,
        t2_views=bench_octree.HEAD_VIEWS[:1], t2_frames=1, t1_sizes=(16,), t1_views=bench_octree.PHANTOM_VIEWS[:1],
        t1_frames=1, knob_views=((90.0, 0.0, 0.0),), knob_frames=1, mimd_sizes=(16, 24), mimd_filters=("trilinear",),
        mimd_workers=(1, 2), mimd_frames=1, spread_frames=0, stab_shapes=((16, 16, 16), (1, 1, 1), (12, 7, 20)),
        stab_angles=(0.0, 90.0), cont_head=False,
    )
