"""Request ids, the access log and ``GET /metrics`` (prometheus-client).

Every request gets an id - the client's ``X-Request-Id`` if it is a short token
(1-64 of ``A-Z a-z 0-9 _ . -``), else a new one - returned as ``X-Request-Id`` and written
on its one access-log line (logger ``permweb.access``, one JSON object per line): id,
method, route, status, ms, and for renders the volume, a hash of the render parameters,
the server's queue and render ms and the worker pid(s).

``/metrics`` (text exposition format): request counts and latency histograms by route and
status, the render server's queue depth, busy workers, worker restarts and volume bytes in
shared memory (asked from its STATUS at scrape time), and render ms by pipeline stage.  The
registry is per app, so several apps in one process (tests) do not collide.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import time
import uuid

from fastapi import APIRouter, FastAPI, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest

from web.client import RenderServerUnavailable

access_log = logging.getLogger("permweb.access")
_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_MS_BUCKETS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 30000, 60000)

router = APIRouter(tags=["health"])


class Metrics:
    def __init__(self):
        r = self.registry = CollectorRegistry()
        self.requests = Counter("permweb_http_requests", "HTTP requests answered", ["route", "method", "status"], registry=r)
        self.latency = Histogram("permweb_http_request_duration_seconds", "HTTP request latency", ["route", "method", "status"],
                                 buckets=tuple(b / 1e3 for b in _MS_BUCKETS), registry=r)
        self.stage_ms = Histogram("permweb_render_stage_ms", "renderer time per pipeline stage (ran or cached)", ["stage"],
                                  buckets=_MS_BUCKETS, registry=r)
        self.queue_depth = Gauge("permweb_queue_depth", "render requests waiting for a worker", registry=r)
        self.queue_capacity = Gauge("permweb_queue_capacity", "render queue slots", registry=r)
        self.busy_workers = Gauge("permweb_busy_workers", "render workers rendering now", registry=r)
        self.workers = Gauge("permweb_workers", "render workers alive", registry=r)
        self.restarts = Gauge("permweb_worker_restarts", "render workers that died and were replaced since start", registry=r)
        self.volume_bytes = Gauge("permweb_volume_bytes", "bytes of volumes in shared memory", registry=r)
        self.up = Gauge("permweb_render_server_up", "1 if the render server answered STATUS", registry=r)

    def observe_render(self, header: dict) -> None:
        for st in header.get("stages", []):
            if st.get("status") != "skipped":
                self.stage_ms.labels(st.get("name", "?")).observe(float(st.get("ms", 0.0)))

    def set_status(self, st: dict | None) -> None:
        self.up.set(0 if st is None else 1)
        if st is None:
            return
        ws = st.get("workers", [])
        self.queue_depth.set(st["queue"]["waiting"])
        self.queue_capacity.set(st["queue"]["capacity"])
        self.busy_workers.set(sum(w["state"] == "busy" for w in ws))
        self.workers.set(len(ws))
        self.restarts.set(st.get("stats", {}).get("crashed", 0))
        self.volume_bytes.set(st.get("volume_bytes", 0))


def params_hash(params: dict) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:12]


def install(app: FastAPI) -> None:
    app.state.metrics = Metrics()
    app.add_middleware(Observe)


class Observe:
    """Pure ASGI middleware (the outermost): request id, metrics, the access-log line."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        rid = ""
        for k, v in scope.get("headers", ()):
            if k == b"x-request-id":
                rid = v.decode("latin-1")
        rid = rid if _ID_RE.match(rid) else uuid.uuid4().hex
        state = scope.setdefault("state", {})
        state["request_id"] = rid
        t0 = time.perf_counter()
        status = [500]

        async def send_with_id(message):
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                message = {**message, "headers": [*message.get("headers", []), (b"x-request-id", rid.encode())]}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            dt = time.perf_counter() - t0
            route = _route_label(scope)
            if route.startswith("/static"):
                route = "/static"
            m: Metrics = scope["app"].state.metrics
            st = str(status[0])
            m.requests.labels(route, scope["method"], st).inc()
            m.latency.labels(route, scope["method"], st).observe(dt)
            line = {"id": rid, "method": scope["method"], "route": route, "status": status[0], "ms": round(dt * 1e3, 3)}
            line.update(state.get("access", {}))
            access_log.info(json.dumps(line, default=str))


def _route_label(scope) -> str:
    """The route's path template with its router prefix ("/api/v1/volumes/{name}"): a
    bounded label set, whatever the clients send."""
    tmpl = getattr(scope.get("route"), "path", None)
    if tmpl is None:
        return scope.get("state", {}).get("route") or "unmatched"
    path = scope["path"]
    if "{" not in tmpl:
        return path[:-len(tmpl)] + tmpl if path.endswith(tmpl) else tmpl
    head = tmpl.split("{", 1)[0]
    i = path.find(head)
    return path[:i] + tmpl if i > 0 else tmpl


def note_render(request: Request, volume: str, params: dict, header: dict | None = None) -> None:
    """What the access-log line of a render says beyond the HTTP fields; the stage metrics."""
    a = getattr(request.state, "access", None)
    if a is None:  # the second call of a request (with the reply) reuses the first one's hash
        a = {"volume": volume, "params_hash": params_hash(params)}
    if header is not None:
        a.update(queue_ms=header.get("queue_ms"), render_ms=header.get("render_ms"), worker=header.get("worker_pids"))
        request.app.state.metrics.observe_render(header)
    request.state.access = a


@router.get("/metrics", summary="Prometheus metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {}}, "description": "text exposition format"}})
async def metrics(request: Request) -> Response:
    m: Metrics = request.app.state.metrics
    try:
        st = await request.app.state.client.status()
    except RenderServerUnavailable:
        st = None
    m.set_status(st)
    return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)
