"""PermWeb through its service: ``X-Render-Ms`` (the renderer's time in the worker) and the
HTTP wall time of ``POST /api/v1/render``, for ``--service`` rows of the peer benchmark.

One stack (render server with one worker + web tier, server.testing.running_stack) per
volume, on loopback; a volume that is not built in is handed over as a ``.npy`` in a
temporary directory (its name is the file's stem).  The TF goes as custom control points
in the JSON body, so the service renders the same scene as the in-process call.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from renderer import RenderParams


class ServicePeer:
    def __init__(self, vol, builtin: bool):
        from server.testing import running_stack

        self._tmp = tempfile.TemporaryDirectory(prefix="permweb-peers-service-")
        tmp = Path(self._tmp.name)
        if builtin:
            source, self.name = vol.name, vol.name
        else:
            self.name = "peer_" + "".join(c if c.isalnum() else "_" for c in vol.name)
            source = str(tmp / f"{self.name}.npy")
            np.save(source, vol.data)
        self._stack = contextlib.ExitStack()
        try:
            rs, web = self._stack.enter_context(running_stack(tmp / "stack", [source], workers=1))
        except BaseException:
            self._tmp.cleanup()
            raise
        self.url = web.url + "/api/v1/render"

    def render(self, p: RenderParams) -> tuple[float, float]:
        """(X-Render-Ms, HTTP wall ms) of one PNG render of ``p`` at native size."""
        body = {
            "volume": self.name, "rx": p.rx, "ry": p.ry, "rz": p.rz, "mode": p.mode, "filter": p.filter,
            "classification": p.classification, "shading": p.shading, "gradient": p.gradient, "ka": p.ka,
            "kd": p.kd, "ks": p.ks, "shininess": p.shininess, "ert": p.ert, "sampling": p.sampling,
            "octree": p.octree, "octree_threshold": p.octree_threshold, "format": "png",
            "tf": [list(pt) for pt in p.tf.points],
        }
        req = urllib.request.Request(self.url, data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
        t = time.perf_counter()
        with urllib.request.urlopen(req, timeout=600) as r:
            r.read()
            ms = float(r.headers["X-Render-Ms"])
        return ms, (time.perf_counter() - t) * 1e3

    def close(self) -> None:
        self._stack.close()
        self._tmp.cleanup()
