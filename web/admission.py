"""The web tier's fast 503 (issue 10, defect 4): a render that cannot be admitted is
refused before anything is parsed, validated or sent.

The render server admits at most ``workers + queue_length`` renders (server/scheduler.py)
and answers BUSY beyond that.  Under a burst, asking it costs every refused request the
whole web path (HTTP parsing, FastAPI, pydantic, a socket round trip) on the same busy
cores, so 503s queued behind each other for hundreds of ms.  This pure ASGI middleware
counts this web tier's renders in flight; once they fill the render server's capacity
(learned from its STATUS, refreshed every few seconds in the background) a new render gets
503 + Retry-After at once.  It only ever refuses what the render server would refuse too
(its count is a subset of what the render server holds), and the render server's own
admission stays the authority: with several web tiers, or before the capacity is known,
requests go through as before.
"""

from __future__ import annotations

import asyncio
import json
import math
import time

#: Paths whose requests take a render-server queue slot.
RENDER_PATHS = ("/api/v1/render",)
REFRESH_S = 5.0


class Admission:
    """The counts and the render server's capacity (``app.state.admission``)."""

    def __init__(self, client, retry_after: int):
        self.client, self.min_retry = client, retry_after
        self.inflight = 0
        self.capacity: int | None = None
        self.workers = 1
        self.avg_ms = 500.0
        self._fetched = -math.inf
        self._refreshing = False

    def full(self) -> bool:
        self._maybe_refresh()
        return self.capacity is not None and self.inflight >= self.capacity

    def retry_after(self) -> int:
        return max(self.min_retry, math.ceil(self.inflight * self.avg_ms / 1e3 / max(1, self.workers)))

    def update(self, st: dict | None) -> None:
        """From a STATUS reply (None: unreachable - no fast path until it answers)."""
        self._fetched = time.monotonic()
        if st is None:
            self.capacity = None
            return
        self.workers = max(1, int(st.get("configured_workers", 1)))
        self.capacity = self.workers + int(st["queue"]["capacity"])
        self.avg_ms = float(st.get("avg_frame_ms") or self.avg_ms)

    def _maybe_refresh(self) -> None:
        if self._refreshing or time.monotonic() - self._fetched < REFRESH_S:
            return
        self._refreshing = True
        asyncio.get_running_loop().create_task(self._refresh())

    async def _refresh(self) -> None:
        try:
            self.update(await self.client.status())
        except Exception:  # noqa: BLE001 - unreachable or odd
            self.update(None)
        finally:
            self._refreshing = False


class Admit:
    """Pure ASGI middleware: a render beyond the capacity gets 503 + Retry-After at once."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["path"] not in RENDER_PATHS:
            return await self.app(scope, receive, send)
        a: Admission = scope["app"].state.admission
        if a.full():
            scope.setdefault("state", {})["route"] = scope["path"]
            body = json.dumps({"detail": f"render server busy: {a.inflight} renders in flight fill its {a.capacity} "
                                         f"slots; retry later"}).encode()
            await send({"type": "http.response.start", "status": 503,
                        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                    (b"retry-after", str(a.retry_after()).encode())]})
            await send({"type": "http.response.body", "body": body})
            return
        a.inflight += 1
        try:
            await self.app(scope, receive, send)
        finally:
            a.inflight -= 1
