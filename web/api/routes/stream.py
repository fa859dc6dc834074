"""WebSocket /api/v1/stream: view messages in, encoded frames out (the viewer's channel).

The protocol, the newest-view-wins rule and the draft settings are web/stream.py's.
"""

from __future__ import annotations

from fastapi import APIRouter, WebSocket

from web.stream import StreamSession

router = APIRouter(tags=["stream"])


@router.websocket("/stream")
async def stream(ws: WebSocket) -> None:
    await ws.accept()
    state = ws.app.state
    await StreamSession(ws, state.client, state.settings, state.calibrations).run()
