"""server.scheduler without processes: the split policy, admission checks, the reply."""

from __future__ import annotations

import collections

import pytest

from server.calibrations import Calibrations
from server.config import Settings
from server.protocol import ErrorCode, MsgType
from server.scheduler import Scheduler, split_count, unknown_volume, volume_deleted


def test_split_policy_bricks_only_for_a_lone_request_on_idle_workers():
    assert split_count(idle=2, waiting=0, can_brick=False) == 1  # renderer without bricks: whole frames
    assert split_count(idle=4, waiting=0, can_brick=True) == 4  # lone request: all idle workers
    assert split_count(idle=4, waiting=3, can_brick=True) == 1  # others waiting: one frame per worker
    assert split_count(idle=1, waiting=0, can_brick=True) == 1


class _Store:
    """The two things validate() asks of a VolumeStore."""

    def __init__(self, names):
        self._names = list(names)

    def __contains__(self, name):
        return name in self._names

    def __getitem__(self, name):
        return type("SV", (), {"stats": {"vmin": 0.0, "vmax": 255.0}})()

    def names(self):
        return list(self._names)


@pytest.fixture
def sched():
    s = Settings(max_size=512)
    return Scheduler(s, _Store(["ball"]), collections.Counter(), supervisor=None,
                     calibrations=Calibrations(1, 1), cores=2)


def test_validate_names_the_field_and_its_code(sched):
    m = sched.validate({"volume": "nope"})
    assert m.type == MsgType.ERROR and m.header["code"] == ErrorCode.UNKNOWN_VOLUME.value
    assert m.header["field"] == "volume" and m.header["allowed"] == ["ball"]
    for header, field in (({"format": "tiff"}, "format"), ({"size": 8}, "size"), ({"size": 1024}, "size"),
                          ({"params": "x"}, "params"), ({"params": {"mode": "sideways"}}, "mode"),
                          ({"quality": {"budget_ms": 0}}, "budget_ms"), ({"quality": {"budget_ms": True}}, "budget_ms"),
                          ({"quality": {"budget_ms": float("inf")}}, "budget_ms"), ({"quality": 5}, "budget_ms")):
        m = sched.validate({"volume": "ball", **header})
        assert m.type == MsgType.ERROR and m.header["code"] == "bad_params" and m.header["field"] == field, header


def test_validate_passes_a_good_header_through_with_defaults(sched):
    v = sched.validate({"volume": "ball", "params": {"rx": 10.0}, "size": 64, "quality": {"budget_ms": 50}})
    assert v == {"volume": "ball", "params": {"rx": 10.0}, "format": "png", "size": 64, "quality": {"budget_ms": 50.0}}
    assert sched.validate({"volume": "ball"})["params"] == {}


def test_error_replies_carry_their_code():
    m = unknown_volume("x", ["a", "b"])
    assert m.header == {"code": "unknown_volume", "message": "unknown volume 'x'; loaded: a, b", "field": "volume",
                        "allowed": ["a", "b"]}
    m = volume_deleted("x", MsgType.FAIL)
    assert m.type == MsgType.FAIL and m.header["code"] == "volume_deleted" and m.header["field"] == "volume"
