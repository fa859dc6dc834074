"""The web tier's calibration cache: one background calibration at a time, not queued,
and a bounded (LRU) state.  A stand-in render client counts the QUALITY calls; the real
stack path is tests/web/test_stream.py."""

from __future__ import annotations

import asyncio

from web.calibration_cache import Calibrations


class _Client:
    def __init__(self):
        self.calls, self.release = [], asyncio.Event()

    async def quality(self, volume, scene):
        self.calls.append(scene)
        await self.release.wait()
        return {}


def test_one_calibration_at_a_time_and_a_second_is_not_queued():
    async def go():
        cal, client = Calibrations(), _Client()
        started = [cal.start(client, f"k{i}", "v", {"tf": f"t{i}"}) for i in range(10)]
        assert started == [True] + [False] * 9 and cal.running
        client.release.set()
        await asyncio.sleep(0.01)
        assert not cal.running and cal.ready("k0") and not cal.ready("k1")
        assert len(client.calls) == 1  # the nine refused were dropped, not run later
        assert cal.start(client, "k1", "v", {"tf": "t1"})  # asked again once the first is done
        await asyncio.sleep(0.01)
        assert cal.ready("k1") and len(client.calls) == 2

    asyncio.run(go())


def test_the_state_is_bounded_least_recently_used_first():
    async def go():
        cal, client = Calibrations(), _Client()
        client.release.set()
        n = Calibrations.MAX_SCENES
        for i in range(n + 5):
            assert cal.start(client, f"k{i}", "v", {})
            await asyncio.sleep(0)
            await asyncio.sleep(0)
            assert cal.ready("k0")  # used by every draft: k0 stays
        assert len(cal.state) == n
        assert cal.ready("k0") and not any(f"k{i}" in cal.state for i in range(1, 6)) and cal.ready(f"k{n + 4}")

    asyncio.run(go())
