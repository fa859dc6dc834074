"""Dependencies shared by the routes (as in the FastAPI full-stack template's api/deps.py):
the settings, the render-server client and the upload storage live on ``app.state``, set by the lifespan.
They are ``async`` only so that FastAPI calls them inline: a plain ``def`` dependency runs in
its thread pool, a thread round trip per dependency per request for reading an attribute."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.config import Settings
from server.storage import Storage
from web.client import RenderClient


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_client(request: Request) -> RenderClient:
    return request.app.state.client


async def get_storage(request: Request) -> Storage:
    return request.app.state.storage


SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]
ClientDep = Annotated[RenderClient, Depends(get_client)]
