"""GET and POST /api/v1/render -> image/png or image/gif.

Both take the same fields (:class:`web.models.RenderRequest`): GET as query parameters,
POST as a JSON object (:class:`web.models.RenderBody`, where ``tf`` may also be custom
control points ``[[value, r, g, b, a], ...]``; GET refuses those with a 422 saying so).
``window_center`` + ``window_width`` (both, or neither) render the grey window ramp
instead of ``tf``.  ``quality=auto&budget_ms=N`` lets the render server choose the most
accurate calibrated setting predicted to fit N ms (the first request for a scene waits for
its calibration).  The answer carries
  X-Render-Ms    the renderer's own time for the frame (sum of its stages)
  X-Stages       which stages ran / were cached / were skipped ("gradient=skipped, ...")
  X-Workers      how many render workers took part (1 for a whole frame, more for bricks)
  X-Quality      (quality=auto) the chosen setting's label, "; over budget" when even the
                 fastest calibrated setting is predicted to exceed the budget
  X-Quality-Predicted-Ms, X-Quality-Error, X-Calibrated (whether this request calibrated)
and, for diagnostics, X-Encode-Ms, X-Queue-Ms (waiting for a worker), X-Server-Ms (time
inside the render server), X-Worker-Pids, X-Native-Size (the render's own rows x cols).

While the render is pending the route also waits for the HTTP client's disconnect; if
the client goes first the render-server call is cancelled, which closes its socket, and
the render server drops the job if it has not started it.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, Request, Response

from renderer.image import media_type
from server.scene import header_value
from web.api.deps import ClientDep, SettingsDep, QueryModelRoute, QueryOf
from web.errors import field_error, unprocessable
from web.models import RenderBody, RenderRequest
from web.observability import note_render

router = APIRouter(tags=["render"], route_class=QueryModelRoute)

IMAGE_RESPONSES = {
    200: {"content": {"image/png": {}, "image/gif": {}}, "description": "the rendered image"},
    404: {"description": "unknown volume"},
    422: {"description": "a parameter is invalid; `detail[].field` names it and `allowed` says what it accepts"},
    503: {"description": "render server unreachable or busy (Retry-After)"},
}


async def until_disconnected(request: Request) -> None:
    """Returns when the HTTP client disconnects (shared with the turntable)."""
    while True:
        msg = await request.receive()
        if msg["type"] == "http.disconnect":
            return


def render_header(q: RenderRequest | RenderBody, settings, where: str) -> tuple[dict | None, list[dict]]:
    """(the render server's RENDER header, None) for a validated request, or (None, the
    field errors) for what the model alone cannot check: the configured size limit and the
    rules across fields.  Shared with the stream (web/stream.py)."""
    if q.size is not None and q.size > settings.max_size:
        return None, [field_error("size", f"Input should be less than or equal to {settings.max_size}",
                                  "less_than_equal", where, q.size)]
    cross = q.cross_field_errors(where)
    if cross:
        return None, [field_error(f, msg, where=where) for f, msg in cross]
    header = {"volume": q.volume, "params": q.render_params(), "format": q.format, "size": q.size}
    if q.quality_header():
        header["quality"] = q.quality_header()
    return header, []


async def render_response(request: Request, q: RenderRequest | RenderBody, client, settings, where: str) -> Response:
    header, errors = render_header(q, settings, where)
    if errors:
        return unprocessable(errors)
    note_render(request, q.volume, header)
    call = asyncio.ensure_future(client.render(header))
    gone = asyncio.ensure_future(until_disconnected(request))
    try:
        await asyncio.wait({call, gone}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        gone.cancel()
        if not call.done():
            call.cancel()  # the client left: closing the socket tells the render server
            with contextlib.suppress(asyncio.CancelledError):
                await call
    if call.cancelled():
        return Response(status_code=499)  # nobody is listening any more
    m = call.result()  # raises RenderServerBusy / RenderFailed / RenderServerUnavailable -> errors.py
    h = m.header
    note_render(request, q.volume, header, h)
    rows, cols = h.get("native_shape", [0, 0])
    headers = {
        "X-Render-Ms": f"{h.get('render_ms', 0):.3f}",
        "X-Stages": h.get("stages_header", ""),
        "X-Workers": str(h.get("workers", 1)),
        "X-Worker-Pids": ",".join(str(p) for p in h.get("worker_pids", [])),
        "X-Encode-Ms": f"{h.get('encode_ms', 0):.3f}",
        "X-Queue-Ms": f"{h.get('queue_ms', 0):.3f}",
        "X-Server-Ms": f"{h.get('server_ms', 0):.3f}",
        "X-Native-Size": f"{rows}x{cols}",
        "Cache-Control": "no-store",
    }
    if h.get("quality"):
        qh = h["quality"]
        headers.update({"X-Quality": header_value(qh), "X-Quality-Predicted-Ms": f"{qh['predicted_ms']:.3f}",
                        "X-Quality-Error": f"{qh['error']:.6g}", "X-Calibrated": "yes" if h.get("calibrated") else "no"})
    return Response(content=m.payload, media_type=media_type(q.format), headers=headers)


@router.get("/render", responses=IMAGE_RESPONSES, response_class=Response, summary="Render (query parameters)")
async def render_get(request: Request, q: QueryOf(RenderRequest), client: ClientDep,
                     settings: SettingsDep):
    return await render_response(request, q, client, settings, "query")


@router.post("/render", responses={**IMAGE_RESPONSES, 400: {"description": "the body is not valid JSON"}}, response_class=Response, summary="Render (JSON body)")
async def render_post(request: Request, q: RenderBody, client: ClientDep, settings: SettingsDep):
    return await render_response(request, q, client, settings, "body")
