"""The viewer's frame stream: one WebSocket session (``/api/v1/stream``, web/api/routes/stream.py).

Protocol (JSON text messages from the client, JSON + binary from the server):

  client -> {"seq": 7, "rx": 30, "ry": 10, ..., "draft": true, "format": "jpeg"}
            a view: every field of POST /api/v1/render (:data:`StreamView` extends
            :data:`web.models.RenderBody`, so the same pydantic model validates it), plus
            ``seq`` (the client's sequence number, echoed), ``draft`` (the cheap setting,
            for frames during a drag) and ``calibrate`` (a full frame: calibrate its scene
            for the drafts' quality=auto in the background); ``format`` is png (default),
            jpeg or webp.
  server -> {"type": "frame", "seq", "quality": "draft" | "full", "setting", "render_ms",
             "stages", "native", "server_ms", "queue_ms", "encode_ms", "bytes", "format",
             "received", "rendered", "dropped"} followed by one binary message: the image.
            {"type": "error", "seq", "detail": [{field, msg, allowed?}], "message"}: the
             view was invalid (the same items as a 422 of the HTTP API), or not a JSON text
             message (a binary one, seq null); the session goes on.
            {"type": "busy", "seq", "retry_after", "message"}: the render server is full;
             the client retries (the page says "busy, retrying").
            {"type": "failed", "seq", "status", "detail"}: any other render failure.

One frame is in flight per session and the newest view wins: a view that arrives while a
render runs replaces the one waiting, which is dropped without being rendered (counted in
``dropped``).  Views are rendered in arrival order and their frames are sent in that order,
so a frame never follows a newer one; a view whose ``seq`` is not above the last one
accepted is dropped as stale.

Drafts: with a calibration table for the scene known to this web tier, ``quality=auto``
with budget :data:`DRAFT_BUDGET_MS`; until then the rule :data:`DRAFT_RULE` (zero-order
hold, half sampling, i.e. half the image side, and the native size rather than an upscaled
one).  The table is fetched in the background (server/calibrations.py) when a full frame of
the scene is asked for, i.e. once the user paused on it; drafts never start one, since
every value of a dragged opacity or window slider is a new scene (see :class:`web.calibration_cache.Calibrations`).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
from typing import Literal

from fastapi import WebSocket, WebSocketDisconnect
from PIL import Image
from pydantic import Field, ValidationError, create_model

from renderer.params import DRAFT_SAMPLING
from server.scene import header_value, scene_key
from web.api.routes.render import render_header
from web.calibration_cache import Calibrations
from web.client import RenderFailed, RenderServerBusy, RenderServerUnavailable
from web.errors import describe_errors, field_error, render_failed_response
from web.models import RenderBody


STREAM_FORMATS = ("png", "jpeg", "webp")
#: The page's pause (ms) after the last movement before it asks for the full frame (the
#: scene the user settled on: the one worth a calibration).  web/pages.py hands it and the
#: rule below to web/static/viewer.js, bench/bench_viewer.py plays it.
REFINE_MS = 150
#: The rule-based cheap setting of a draft (before a calibration table exists).
DRAFT_RULE = {"filter": "zoh", "sampling": DRAFT_SAMPLING}
DRAFT_RULE_LABEL = f"rule: zoh, sampling {DRAFT_SAMPLING:g}, native size"
#: Render-time budget (ms) of a calibrated draft: under the frame interval of a smooth drag,
#: leaving room for the service around the render (queue, encode, socket, browser decode);
#: the arithmetic is in docs/performance.md ("Interactive viewer: reading the figures").
DRAFT_BUDGET_MS = 40.0
JPEG_QUALITY = 85

StreamView = create_model(
    "StreamView", __base__=RenderBody,
    __doc__="A view message of /api/v1/stream: the render fields plus the stream's own.",
    seq=(int, Field(0, ge=0, description="the client's sequence number, echoed by the frame")),
    draft=(bool, Field(False, description="render the cheap draft setting (during a drag)")),
    calibrate=(bool, Field(True, description="drafts from the scene's quality=auto table, which a full frame "
                                              "has calibrated in the background; false: drafts keep the rule")),
    format=(Literal[STREAM_FORMATS], Field("png", description="png, jpeg or webp")),
)


def transcode(png: bytes, fmt: str) -> bytes:
    """The render server's PNG as JPEG or WebP (Pillow); PNG unchanged."""
    if fmt == "png":
        return png
    img = Image.open(io.BytesIO(png))
    buf = io.BytesIO()
    img.save(buf, format="JPEG" if fmt == "jpeg" else "WEBP", quality=JPEG_QUALITY)
    return buf.getvalue()


class StreamSession:
    """One client's stream: a receiver that keeps only the newest view, a renderer that
    renders it, one at a time."""

    def __init__(self, ws: WebSocket, client, settings, calibrations: Calibrations):
        self.ws, self.client, self.settings, self.cal = ws, client, settings, calibrations
        self.pending: StreamView | None = None
        self.wake = asyncio.Event()
        self.last_seq = -1
        self.received = self.rendered = self.dropped = 0

    async def run(self) -> None:
        renderer = asyncio.ensure_future(self._render_loop())
        try:
            await self._receive_loop()
        except WebSocketDisconnect:
            pass
        finally:
            renderer.cancel()  # cancels an in-flight render: its socket closes, the render server drops it
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
                await renderer

    async def _receive_loop(self) -> None:
        while True:
            msg = await self.ws.receive()
            if msg["type"] == "websocket.disconnect":
                raise WebSocketDisconnect(msg.get("code", 1000))
            text = msg.get("text")
            if text is None:  # a binary message: views are JSON text
                problem = f"a view is a JSON text message, not a binary one ({len(msg.get('bytes') or b'')} bytes)"
                await self._send({"type": "error", "seq": None, "detail": [field_error(None, problem, where="body")],
                                  "message": problem})
                continue
            try:
                data = json.loads(text)
                if not isinstance(data, dict):
                    raise ValueError("a view message is a JSON object")
            except ValueError as e:
                await self._send({"type": "error", "seq": None, "detail": [field_error(None, f"not a JSON object: {e}", where="body")],
                                  "message": f"not a JSON object: {e}"})
                continue
            seq = data.get("seq") if isinstance(data.get("seq"), int) else None
            try:
                view = StreamView.model_validate(data)
            except ValidationError as e:
                detail = describe_errors(e.errors(), StreamView.model_fields)
                await self._error(seq, detail)
                continue
            self.received += 1
            if view.seq <= self.last_seq:
                self.dropped += 1  # stale: older than one already accepted
                continue
            self.last_seq = view.seq
            if self.pending is not None:
                self.dropped += 1  # superseded before it was started
            self.pending = view
            self.wake.set()

    async def _render_loop(self) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            view, self.pending = self.pending, None
            if view is not None:
                await self._render(view)

    def _draft(self, view, header: dict) -> str:
        """Turn ``header`` into the draft's; the setting's label ("auto" when calibrated)."""
        key = scene_key(view.volume, header["params"])
        if view.calibrate and self.cal.ready(key):
            header["quality"] = {"budget_ms": DRAFT_BUDGET_MS}
            header["size"] = None
            return "auto"
        header["params"].update(DRAFT_RULE, sampling=min(DRAFT_RULE["sampling"], header["params"]["sampling"]))
        header["size"] = None
        header.pop("quality", None)
        return DRAFT_RULE_LABEL

    async def _render(self, view) -> None:
        header, errors = render_header(view, self.settings, "body")
        if errors:
            return await self._error(view.seq, errors)
        header["format"] = "png"  # the render server encodes PNG; JPEG / WebP are transcoded here
        setting = self._draft(view, header) if view.draft else ("auto" if header.get("quality") else "as given")
        if not view.draft and view.calibrate:  # the scene the user settled on: its drafts get a table
            self.cal.start(self.client, scene_key(view.volume, header["params"]), view.volume, header["params"])
        try:
            m = await self.client.render(header)
        except RenderServerBusy as e:
            return await self._send({"type": "busy", "seq": view.seq, "message": str(e),
                                     "retry_after": max(e.retry_after, self.settings.retry_after)})
        except RenderServerUnavailable as e:
            return await self._send({"type": "failed", "seq": view.seq, "status": 503, "detail": str(e)})
        except RenderFailed as e:  # the HTTP API's mapping (404 unknown volume, 422, 504, ...)
            resp = render_failed_response(e, "body", self.settings.retry_after)
            body = json.loads(resp.body)
            if resp.status_code == 422:
                return await self._error(view.seq, body["detail"])
            return await self._send({"type": "failed", "seq": view.seq, "status": resp.status_code, **body})
        h = m.header
        payload = await asyncio.to_thread(transcode, m.payload, view.format) if view.format != "png" else m.payload
        if h.get("quality"):
            setting = header_value(h["quality"])
        self.rendered += 1
        meta = {
            "type": "frame", "seq": view.seq, "quality": "draft" if view.draft else "full", "setting": setting,
            "render_ms": h.get("render_ms", 0.0), "stages": h.get("stages_header", ""), "native": h.get("native_shape"),
            "server_ms": h.get("server_ms"), "queue_ms": h.get("queue_ms"), "encode_ms": h.get("encode_ms"),
            "workers": h.get("workers", 1), "bytes": len(payload), "format": view.format,
            "received": self.received, "rendered": self.rendered, "dropped": self.dropped,
        }
        await self._send(meta)
        await self.ws.send_bytes(payload)

    async def _error(self, seq, detail: list[dict]) -> None:
        message = "; ".join(f"{e['field']}: {e['msg']}" if e.get("field") else e["msg"] for e in detail)
        await self._send({"type": "error", "seq": seq, "detail": detail, "message": message})

    async def _send(self, obj: dict) -> None:
        await self.ws.send_text(json.dumps(obj, default=_jsonable))


def _jsonable(v):
    return str(v)


