"""The web tier's app factory (structure after the FastAPI full-stack template backend).

  server/config.py     Settings (pydantic-settings, PERMWEB_ prefix), shared with the render server
  web/api/deps.py      SettingsDep, ClientDep (from app.state)
  web/api/main.py      the /api/v1 router; resources in web/api/routes/{render,volumes,quality}.py
  web/upload.py        multipart uploads streamed into the data root (server/storage.py)
  web/api/routes/health.py   /health (liveness), /health/render (render-server readiness)
  web/pages.py         GET / (the form); its labels in web/form.py; web/templates, web/static
  web/errors.py        422 / 404 / 503 / 504 / 500 as JSON with messages, never tracebacks;
                       the render server's ErrorCode -> HTTP status table
  web/client.py        the asyncio render-server client (Unix socket or TCP loopback)
  web/admission.py     the fast 503 + Retry-After once this tier's renders fill the render server
  web/observability.py X-Request-Id, the access log (permweb.access), GET /metrics

The lifespan creates the client; it opens connections as requests need them, so the web
tier starts and answers /health even while the render server is down (503 elsewhere).
Run with ``permweb web`` / ``permweb serve``, or ``uvicorn --factory web.main:create_app``.
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from importlib import resources

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from server.config import Settings, get_settings
from server.storage import Storage
from web import errors, observability, pages
from web.api.main import api_router
from web.admission import Admission, Admit
from web.api.routes import health
from web.client import RenderClient, RenderServerUnavailable
from web.api.routes.turntable import TurntableJobs
from web.calibration_cache import Calibrations

log = logging.getLogger("permweb.web")
API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        client: RenderClient = app.state.client
        app.state.storage.clean_staging()  # uploads cut off by a crash of an earlier web tier
        try:  # not fatal: the render server may start later (docker-compose, permweb serve)
            st = await client.status()
            app.state.admission.update(st)
            log.info("render server %s: %d of %d workers ready", client.address, st.get("ready", 0), st.get("configured_workers", 0))
        except RenderServerUnavailable as e:
            log.warning("%s; renders answer 503 until it is up", e)
        yield
        await client.aclose()

    app = FastAPI(
        title="PermWeb",
        summary="Remote volume rendering by permutation warping",
        description="Renders CT/MRI volumes on the server (render server with forked workers) and answers "
                    "PNG or GIF. Parameters are the renderer's own (same names as `permweb render`).",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.client = RenderClient(settings.render_address, timeout=settings.client_timeout)
    app.state.calibrations = Calibrations()  # the stream's drafts: scenes with a quality table
    app.state.turntable_progress = TurntableJobs()  # turntable job id -> progress, bounded
    app.state.storage = Storage(settings.data_root, max_bytes=settings.max_upload_bytes)
    errors.install(app)
    app.state.admission = Admission(app.state.client, settings.retry_after)
    app.add_middleware(Admit)
    observability.install(app)  # outermost: the fast 503s are counted and logged too
    app.include_router(api_router, prefix=API_PREFIX)
    app.include_router(health.router)
    app.include_router(observability.router)
    app.include_router(pages.router)
    app.mount("/static", StaticFiles(directory=str(resources.files("web") / "static")), name="static")
    return app
