"""GET /api/v1/volumes: what the render server has loaded (each volume once, in shared memory)."""

from __future__ import annotations

from fastapi import APIRouter

from web.api.deps import ClientDep
from web.models import VolumeList

router = APIRouter(tags=["volumes"])


@router.get("/volumes", response_model=VolumeList, summary="Loaded volumes: name, shape, dtype, spacing, value range, presets")
async def list_volumes(client: ClientDep) -> dict:
    return {"volumes": await client.volumes()}
