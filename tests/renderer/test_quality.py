"""The quality knob (renderer/quality.py): frontier, monotone choice, impossible budgets."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from renderer import quality
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan
from renderer.pipeline import render
from renderer.volume import Volume


def _cal(pairs):
    pts = [quality.Point({"filter": "zoh", "classification": "pre", "sampling": 1.0, "ert": 1.0, "octree_threshold": float(i)}, ms, err)
           for i, (ms, err) in enumerate(pairs)]
    return quality.Calibration("v", pts, ())


POINTS = st.lists(st.tuples(st.floats(1, 1000), st.floats(0, 1)), min_size=1, max_size=12)


@settings(max_examples=200, deadline=None)
@given(pairs=POINTS, b1=st.floats(0.5, 2000), b2=st.floats(0.5, 2000))
def test_larger_budget_never_picks_a_less_accurate_setting(pairs, b1, b2):
    cal = _cal(pairs)
    lo, hi = sorted((b1, b2))
    a, b = quality.choose(cal, lo), quality.choose(cal, hi)
    assert b.error <= a.error
    if a.fits:
        assert b.fits and a.predicted_ms <= lo


@settings(max_examples=100, deadline=None)
@given(pairs=POINTS)
def test_frontier_is_sorted_and_undominated(pairs):
    cal = _cal(pairs)
    f = cal.frontier
    assert all(x.ms <= y.ms and x.error > y.error for x, y in zip(f, f[1:]))
    for p in cal.points:  # every point is dominated by (or is) a frontier point
        assert any(q.ms <= p.ms and q.error <= p.error for q in f)


def test_impossible_budget_gets_the_fastest_and_says_so():
    cal = _cal([(10.0, 0.5), (50.0, 0.1), (200.0, 0.0)])
    c = quality.choose(cal, 1.0)
    assert not c.fits and c.predicted_ms == 10.0
    assert quality.choose(cal, 60.0).error == 0.1 and quality.choose(cal, 1e6).error == 0.0


def test_calibration_on_a_phantom_ranks_the_reference_as_exact():
    vol = Volume(shepp_logan(24))
    cands = (quality.CANDIDATES[0], quality.CANDIDATES[5], quality.REFERENCE)
    cal = quality.calibrate(vol, RenderParams(tf="grey", shading=True), angles=((20, -30, 10),), frames=1, candidates=cands)
    errs = {p.label: p.error for p in cal.points}
    assert errs[quality.label(quality.REFERENCE)] == 0.0
    assert errs[quality.label(quality.CANDIDATES[0])] > errs[quality.label(quality.CANDIDATES[5])] > 0.0


def test_on_grid_is_identity_on_the_same_grid_and_tracks_sampling():
    vol = Volume(shepp_logan(20))
    a = render(vol, RenderParams(10, 20, 30, tf="grey"))
    assert np.abs(quality.on_grid(a, a) - a.image).max() < 1e-6
    fine = render(vol, RenderParams(10, 20, 30, tf="grey", sampling=2.0))
    # the native render seen on the fine grid is close to the fine render (same scene)
    assert quality.rms(a, fine) < 0.02
