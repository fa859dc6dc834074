"""GET /api/v1/turntable: a looping animated GIF of the volume turning about one axis.

Takes every field of GET /api/v1/render (the start view and the scene) plus ``frames``
(2..:data:`MAX_FRAMES`; outside is a 422 naming the field and its range, like the render
fields'), ``fit`` (default sphere here: one
screen box for every angle, so the picture keeps its size and scale), ``axis`` (x, y or z: frame i adds
``360 i / frames`` degrees to that angle), ``duration_ms`` (per frame) and ``job`` (an id
of the caller's choosing, a uuid4 from the page; one of a job still running is a 409; without
one the server makes a uuid4, returned in X-Turntable-Job; GET /api/v1/turntable/progress/{job} then says how many frames
are done, which the page shows).  The frames are submitted to the render server
concurrently, as many at a time as it has workers, so they render in parallel across
workers; a BUSY frame is retried after the render server's Retry-After.  A client that
leaves cancels the frames not yet rendered, as for a render.  Pillow assembles
the GIF (loop=0: forever).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import time
import uuid
from collections import OrderedDict
from typing import Annotated, Literal

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from PIL import Image
from pydantic import Field, create_model

from web.api.deps import ClientDep, SettingsDep, QueryModelRoute, QueryOf
from web.api.routes.render import render_header, until_disconnected
from web.client import RenderServerBusy
from web.errors import unprocessable
from web.models import ROUTE_RANGES, RenderRequest

router = APIRouter(tags=["turntable"], route_class=QueryModelRoute)

MAX_FRAMES = 120
BUSY_RETRIES = 20
#: How long (s) a finished job's progress stays (:class:`TurntableJobs`).
PROGRESS_KEPT_S = 300.0
ROUTE_RANGES.update(frames=(2, MAX_FRAMES, False), duration_ms=(20, 1000, False))

TurntableQuery = create_model(
    "TurntableQuery", __base__=RenderRequest,
    __doc__="A turntable: the render fields (start view, scene) plus frames, axis, duration and a job id.",
    frames=(int, Field(36, ge=ROUTE_RANGES["frames"][0], le=ROUTE_RANGES["frames"][1],
                       description=f"number of frames, 2..{MAX_FRAMES} (one GIF, rendered while you wait)")),
    axis=(Literal["x", "y", "z"], Field("y", description="the angle that turns: rx, ry or rz")),
    duration_ms=(int, Field(80, ge=ROUTE_RANGES["duration_ms"][0], le=ROUTE_RANGES["duration_ms"][1],
                            description="display time of each frame in ms")),
    # the render field's type (renderer.view.FITS through the registry), another default
    fit=(RenderRequest.model_fields["fit"].annotation, Field("sphere", description="framing; sphere (the default "
         "here) keeps one box for every frame, extent frames are centred on the largest")),
    job=(str | None, Field(None, max_length=64, pattern=r"^[A-Za-z0-9_-]+$",
                           description="an id for GET /api/v1/turntable/progress/{job}")),
)


class TurntableJobs:
    """Progress of turntable jobs (``app.state.turntable_progress``): job id -> [done, frames,
    finished at (monotonic s) or None], oldest first.  A finished job's entry stays
    :data:`PROGRESS_KEPT_S`; at most :data:`MAX_JOBS` entries are kept (the oldest go first),
    so callers that never poll cannot grow it.  Ids are the caller's (a uuid4 from the page)
    or a uuid4 of the server's; an id of a job still running is refused, so two clients
    cannot share one."""

    MAX_JOBS = 256

    def __init__(self):
        self.table: OrderedDict[str, list] = OrderedDict()

    def _expire(self) -> None:
        now = time.monotonic()
        for k in [k for k, v in self.table.items() if v[2] is not None and now - v[2] > PROGRESS_KEPT_S]:
            del self.table[k]

    def get(self, job: str) -> list | None:
        self._expire()
        return self.table.get(job)

    def start(self, job: str, frames: int) -> list | None:
        """The new job's entry; None if ``job`` is running."""
        self._expire()
        old = self.table.get(job)
        if old is not None and old[2] is None:
            return None
        self.table.pop(job, None)
        self.table[job] = entry = [0, frames, None]
        while len(self.table) > self.MAX_JOBS:
            self.table.popitem(last=False)
        return entry


async def _frame(client, header: dict, slots: asyncio.Semaphore) -> bytes:
    for _ in range(BUSY_RETRIES):
        async with slots:
            try:
                return (await client.render(header)).payload
            except RenderServerBusy as e:
                wait = e.retry_after
        await asyncio.sleep(min(wait, 2))
    raise RenderServerBusy("render server stayed busy for the turntable's frames", 1)


def assemble_gif(pngs: list[bytes], duration_ms: int) -> bytes:
    """The frames (PNG bytes, in order) as one looping GIF."""
    frames = [Image.open(io.BytesIO(p)) for p in pngs]
    frames = [f.convert("L") if f.mode in ("L", "LA") else f.convert("RGB") for f in frames]
    w, h = max(f.size[0] for f in frames), max(f.size[1] for f in frames)
    if any(f.size != (w, h) for f in frames):  # fit=extent: frames differ, centred on black
        padded = []
        for f in frames:
            c = Image.new(f.mode, (w, h))
            c.paste(f, ((w - f.size[0]) // 2, (h - f.size[1]) // 2))
            padded.append(c)
        frames = padded
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], loop=0, duration=duration_ms,
                   disposal=1, optimize=False)
    return buf.getvalue()


@router.get("/turntable", response_class=Response, summary="Looping animated GIF of the volume turning",
            responses={200: {"content": {"image/gif": {}}, "description": "the animated GIF"},
                       404: {"description": "unknown volume"}, 409: {"description": "the job id is running"},
                       422: {"description": "a parameter is invalid"}, 503: {"description": "render server busy"},
                       504: {"description": "a frame took longer than the render server's limit"}})
async def turntable(request: Request, q: QueryOf(TurntableQuery), client: ClientDep,
                    settings: SettingsDep):
    header, errors = render_header(q, settings, "query")
    if errors:
        return unprocessable(errors)
    header["format"] = "png"
    angle = "r" + q.axis
    start = header["params"][angle]
    job = q.job or uuid.uuid4().hex
    entry = request.app.state.turntable_progress.start(job, q.frames)
    if entry is None:
        return JSONResponse(status_code=409, content={
            "detail": f"turntable job {job!r} is running: choose another id (the page uses a uuid4)", "field": "job"})
    workers = max(1, getattr(request.app.state.admission, "workers", 1))
    slots = asyncio.Semaphore(workers)

    async def one(i: int) -> bytes:
        h = {**header, "params": {**header["params"], angle: start + 360.0 * i / q.frames}}
        data = await _frame(client, h, slots)
        entry[0] += 1
        return data

    t0 = time.perf_counter()
    frames = asyncio.ensure_future(asyncio.gather(*(one(i) for i in range(q.frames))))
    gone = asyncio.ensure_future(until_disconnected(request))
    try:
        await asyncio.wait({frames, gone}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        entry[2] = time.monotonic()
        gone.cancel()
        if not frames.done():
            frames.cancel()  # the client left: the frames not yet rendered are dropped (their sockets close)
            with contextlib.suppress(asyncio.CancelledError):
                await frames
    if frames.cancelled():
        return Response(status_code=499)
    pngs = frames.result()  # raises RenderServerBusy / RenderFailed / ... -> web/errors.py
    render_s = time.perf_counter() - t0
    gif = await asyncio.to_thread(assemble_gif, list(pngs), q.duration_ms)
    return Response(content=gif, media_type="image/gif", headers={
        "Content-Disposition": f'attachment; filename="turntable-{q.volume}-{q.axis}-{q.frames}.gif"',
        "X-Frames": str(q.frames), "X-Turntable-Job": job, "X-Workers": str(workers), "X-Render-S": f"{render_s:.3f}", "Cache-Control": "no-store"})


@router.get("/turntable/progress/{job}", summary="How many frames of a turntable job are done",
            responses={404: {"description": "no such job (not started, or finished long ago)"}})
async def turntable_progress(job: str, request: Request):
    entry = request.app.state.turntable_progress.get(job)
    if entry is None:
        return JSONResponse(status_code=404, content={"detail": f"no turntable job {job!r} (it may not have started yet)",
                                                      "field": "job"})
    return {"job": job, "done": entry[0], "frames": entry[1], "finished": entry[2] is not None}
