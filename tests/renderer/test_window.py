"""A brick rendered from a window of its resident box equals the brick rendered from the whole volume."""

from __future__ import annotations

import numpy as np
import pytest

from renderer import bricks
from renderer.phantoms import shepp_logan
from renderer.pipeline import RenderParams
from renderer.volume import Volume
from renderer.window import WindowVolume, resident_box

PARAMS = [
    RenderParams(30, -20, 75, tf="mri_head", shading=True, ert=1.0),
    RenderParams(100, 45, -10, mode="mip", filter="zoh"),
    RenderParams(-60, 10, 200, classification="post", shading=True, ert=1.0, sampling=0.5),
    RenderParams(5, 170, 33, mode="average", sampling=2.0),
]


def _window(vol: Volume, start, stop) -> WindowVolume:
    a = np.ascontiguousarray(vol.data[start[2]:stop[2], start[1]:stop[1], start[0]:stop[0]])
    return WindowVolume(a, start, vol.shape, vol.stats, vol.spacing, vol.name)


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: f"{p.mode}-{p.classification}-s{p.sampling}")
def test_brick_from_window_equals_brick_from_whole_volume(p):
    vol = Volume((shepp_logan(48) * 200).astype(np.uint8), spacing=(1.0, 1.0, 1.2), name="sl")
    ref_tasks = bricks.plan(vol, RenderParams(), 4, estimate_cost=False)  # the placement: sampling 1
    tasks = bricks.plan(vol, p, 4, estimate_cost=False)
    for t0, t in zip(ref_tasks, tasks):
        start, stop = resident_box(vol.shape, vol.spacing, t0.lo, t0.hi, min_sampling=min(1.0, p.sampling))
        win = _window(vol, start, stop)
        assert win.held_bytes < vol.data.nbytes
        a, b = bricks.render_part(win, t).subframe, bricks.render_part(vol, t).subframe
        assert (a.row0, a.col0) == (b.row0, b.col0)
        np.testing.assert_array_equal(a.acc, b.acc)
        np.testing.assert_array_equal(a.zfirst, b.zfirst)


def test_read_outside_the_window_is_refused():
    vol = Volume(shepp_logan(20), name="sl")
    t = bricks.plan(vol, RenderParams(), 2, estimate_cost=False)[0]
    win = _window(vol, (0, 0, 0), (20, 20, 4))  # far too thin for brick 0
    with pytest.raises(ValueError, match="outside this brick's window"):
        bricks.render_part(win, t)
