"""The web tier's calibration cache: which scenes have a quality=auto table at the render
server, so the stream's drafts can ask for ``quality=auto`` (web/stream.py).  Tables are
fetched in the background with QUALITY (server/calibrations.py calibrates or answers from
its cache); this module only keeps the state and starts the fetches."""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict

from server.scene import SCENE_FIELDS

log = logging.getLogger("permweb.stream")


class Calibrations:
    """Scenes this web tier has a calibration table for (``app.state.calibrations``):
    scene key -> "pending" | "ready" | "failed", least recently used first.

    A calibration costs seconds of a worker (server/calibrations.py), so the stream starts
    one only for a scene the user settled on (a full frame, not a draft), at most one at a
    time per web tier: :meth:`start` while one is pending is ignored, not queued (the drafts
    of that scene keep the rule; its next full frame asks again).  At most
    :data:`MAX_SCENES` scenes are remembered (LRU), so opacity or window sliders that make
    a new scene per value cannot grow the state; a failed scene is retried after
    :data:`RETRY_S` (the render server was busy, or restarted)."""

    RETRY_S = 30.0
    MAX_SCENES = 32

    def __init__(self):
        self.state: OrderedDict[str, str] = OrderedDict()
        self._failed_at: dict[str, float] = {}
        self._task: asyncio.Task | None = None

    def ready(self, key: str) -> bool:
        if self.state.get(key) != "ready":
            return False
        self.state.move_to_end(key)
        return True

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def start(self, client, key: str, volume: str, params: dict) -> bool:
        """Calibrate ``key``'s scene in the background unless known, recently failed, or
        another calibration is running; True if one was started."""
        st = self.state.get(key)
        if self.running or st in ("pending", "ready") or (
                st == "failed" and time.monotonic() - self._failed_at.get(key, 0.0) < self.RETRY_S):
            return False
        self._set(key, "pending")
        scene = {k: params[k] for k in SCENE_FIELDS if k in params}
        self._task = asyncio.get_running_loop().create_task(self._fetch(client, key, volume, scene))
        return True

    def _set(self, key: str, st: str) -> None:
        self.state[key] = st
        self.state.move_to_end(key)
        while len(self.state) > self.MAX_SCENES:
            old, _ = self.state.popitem(last=False)
            self._failed_at.pop(old, None)

    async def _fetch(self, client, key, volume, scene) -> None:
        try:
            await client.quality(volume, scene)
            self._set(key, "ready")
        except Exception as e:  # noqa: BLE001 - busy, gone, invalid: drafts keep the rule
            log.info("background calibration of %s failed: %s", volume, e)
            self._set(key, "failed")
            self._failed_at[key] = time.monotonic()
