"""server.calibrations: the parent's table cache (in-flight set, LRU, per-volume drop) and
the one place a setting is chosen."""

from __future__ import annotations

from renderer import quality
from server.calibrations import Calibrations, calibration_angles
from server.scene import calibration_to_json, override


def _table(volume: str, ms=(5.0, 20.0, 80.0), errors=(0.3, 0.1, 0.0)) -> dict:
    pts = [quality.Point(dict(c), m, e) for c, m, e in zip(quality.CANDIDATES, ms, errors)]
    cal = quality.Calibration(volume, pts, ((20.0, 30.0, 0.0),))
    return calibration_to_json(cal, volume, {"tf": "grey"}, 1, 1.0)


def test_in_flight_keys_wait_until_their_table_is_kept():
    c = Calibrations(frames=2, angles=1)
    assert not c.waiting("k") and c.get("k") is None
    spec = c.begin("k")
    assert spec == {"angles": calibration_angles(1), "frames": 2} and c.waiting("k")
    assert c.done("k", _table("v"))
    assert not c.waiting("k") and c.get("k")["volume"] == "v"
    assert c.status() == {"cached": 1, "running": 0, "frames": 2, "angles": 1}


def test_a_failed_or_stale_calibration_is_not_kept():
    c = Calibrations(1, 1)
    c.begin("k")
    assert not c.done("k", None) and not c.waiting("k") and c.get("k") is None
    c.begin("k")
    assert not c.done("k", _table("v"), current=False) and c.get("k") is None


def test_least_recently_used_tables_go_first_and_a_volume_takes_its_tables_along():
    c = Calibrations(1, 1, kept=2)
    c.done("a", _table("v1"))
    c.done("b", _table("v2"))
    c.get("a")  # used: "b" is now the oldest
    c.done("c", _table("v1"))
    assert set(c.tables) == {"a", "c"}
    c.drop_volume("v1")
    assert not c.tables


def test_the_choice_is_renderer_quality_choose_and_overrides_the_knobs():
    table = _table("v")
    cal = quality.Calibration("v", [quality.Point(dict(p["setting"]), p["ms"], p["error"]) for p in table["points"]],
                              ((20.0, 30.0, 0.0),))
    for budget in (1.0, 10.0, 30.0, 1e9):
        want = quality.choose(cal, budget)
        choice, params = Calibrations.choose(table, budget, {"tf": "grey", "rx": 10.0, "filter": "zoh"})
        assert choice["label"] == want.label and choice["fits"] == want.fits and choice["budget_ms"] == budget
        assert params == override({"tf": "grey", "rx": 10.0, "filter": "zoh"}, want.setting)
        assert params["octree"] == "auto" and params["rx"] == 10.0
