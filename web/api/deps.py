"""Dependencies shared by the routes (as in the FastAPI full-stack template's api/deps.py):
the settings and the render-server client live on ``app.state``, set by the lifespan."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.config import Settings
from web.client import RenderClient


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_client(request: Request) -> RenderClient:
    return request.app.state.client


SettingsDep = Annotated[Settings, Depends(get_settings)]
ClientDep = Annotated[RenderClient, Depends(get_client)]
