"""quality=auto in the render server's parent: the calibration tables and the choice.

A RENDER may carry ``quality: {budget_ms}``: the render server picks, with
renderer.quality.choose, the most accurate calibrated setting predicted to fit the budget
and renders with it (overriding filter, classification, sampling, ert, octree_threshold;
server.scene.override).  Tables are cached *here, in the parent*, per (volume, scene) - the
scene being every parameter but the view and those knobs (server.scene.scene_key) - LRU,
dropped with their volume.

Why the parent: a per-worker cache would calibrate every scene once per worker (W x 2
angles x 10 candidates x frames renders, seconds each time, and a worker forked later
would start over), and two workers' tables would differ by timing noise, so the same
request could get a different setting depending on the worker it lands on.  With the table
here, the first auto request for a scene is sent to one worker as a ``calibrate`` job (the
reply carries the table); when it is back the request is chosen here and re-queued at the
front as an ordinary frame.  Requests for the same scene that arrive meanwhile wait in
the queue (others pass them: :meth:`Calibrations.waiting`); later ones are chosen here
(microseconds) and dispatched as ordinary frames (or bricks).  The worker never chooses:
its frame job receives a plain setting.

The table is timed on whatever worker ran it, with the numba threads the dispatch gave it;
frames later rendered with fewer threads (a loaded server) take longer than predicted,
which X-Render-Ms shows.  Calibrating jobs run under ``calibration_timeout``, not
``render_timeout``.
"""

from __future__ import annotations

import collections
import logging

from .scene import calibration_from_json, choice_json, override

log = logging.getLogger("permweb.render_server")

#: Calibration tables kept (least recently used first out).
KEPT = 64


def calibration_angles(n: int) -> list[list[float]]:
    """The first ``n`` of renderer.quality.calibrate's own view angles."""
    import inspect

    from renderer import quality

    angles = inspect.signature(quality.calibrate).parameters["angles"].default
    return [list(a) for a in angles[: max(1, n)]]


class Calibrations:
    """Scene key -> calibration table (JSON, server.scene), with the keys being calibrated."""

    def __init__(self, frames: int, angles: int, kept: int = KEPT):
        self.frames, self.angles, self.kept = frames, angles, kept
        self.tables: collections.OrderedDict[str, dict] = collections.OrderedDict()
        self.running: set[str] = set()

    def get(self, key: str) -> dict | None:
        """The cached table (marked recently used), or None."""
        table = self.tables.get(key)
        if table is not None:
            self.tables.move_to_end(key)
        return table

    def waiting(self, key: str) -> bool:
        """True while another request calibrates ``key`` (so this one waits for its table)."""
        return key not in self.tables and key in self.running

    def begin(self, key: str) -> dict:
        """Mark ``key`` as being calibrated; the ``calibrate`` spec of its job."""
        self.running.add(key)
        return {"angles": calibration_angles(self.angles), "frames": self.frames}

    def done(self, key: str, table: dict | None, current: bool = True) -> bool:
        """A calibration of ``key`` ended (``table`` None: it failed or its worker died; a
        later request calibrates again).  ``current`` False: its volume was deleted
        meanwhile and the table is discarded.  True if the table was kept."""
        self.running.discard(key)
        if table is None:
            return False
        if not current:
            log.info("calibration of %s discarded: the volume was deleted meanwhile", table["volume"])
            return False
        self.tables[key] = table
        self.tables.move_to_end(key)
        while len(self.tables) > self.kept:
            self.tables.popitem(last=False)
        log.info("calibrated %s for %s in %.0f ms (worker pid %s): frontier %s", table["volume"], key,
                 table.get("calibration_ms", 0), table.get("pid"), " < ".join(table["frontier"]))
        return True

    def drop_volume(self, name: str) -> None:
        for k in [k for k, t in self.tables.items() if t.get("volume") == name]:
            del self.tables[k]

    @staticmethod
    def choose(table: dict, budget_ms: float, params: dict) -> tuple[dict, dict]:
        """(the choice as JSON, ``params`` with the chosen setting) for a budget."""
        from renderer.quality import choose

        choice = choose(calibration_from_json(table), budget_ms)
        return choice_json(choice, budget_ms), override(params, choice.setting)

    def status(self) -> dict:
        return {"cached": len(self.tables), "running": len(self.running), "frames": self.frames, "angles": self.angles}
