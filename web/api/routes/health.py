"""Health: ``/health`` is the web tier's own liveness (always 200 while it runs);
``/health/render`` asks the render server and is 200 only when at least one worker has
finished its JIT warm-up (``ready`` > 0), else 503 (starting, or unreachable)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from web.api.deps import ClientDep, SettingsDep
from web.client import RenderServerUnavailable

router = APIRouter(tags=["health"])


@router.get("/health", summary="Web tier liveness")
async def health(settings: SettingsDep) -> dict:
    return {"status": "ok", "render_server": settings.render_address}


@router.get("/health/render", summary="Render server readiness (workers warmed up)")
async def health_render(client: ClientDep, settings: SettingsDep, memory: bool = False):
    try:
        st = await client.status(memory=memory)
    except RenderServerUnavailable as e:
        return JSONResponse(status_code=503, content={"status": "unreachable", "detail": str(e)},
                            headers={"Retry-After": str(settings.retry_after)})
    ready = st.get("ready", 0) > 0
    body = {"status": "ready" if ready else "starting", **st}
    if ready:
        return body
    return JSONResponse(status_code=503, content=body, headers={"Retry-After": str(settings.retry_after)})
