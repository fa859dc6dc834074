"""The /api/v1 router: one module per resource under web/api/routes."""

from fastapi import APIRouter

from web.api.routes import quality, render, stream, turntable, volumes

api_router = APIRouter()
api_router.include_router(render.router)
api_router.include_router(volumes.router)
api_router.include_router(quality.router)
api_router.include_router(stream.router)
api_router.include_router(turntable.router)
