"""The web tier's asynchronous client of the render server (asyncio streams).

One connection per request: a Unix-socket connect costs microseconds, and a connection
that belongs to exactly one request is what lets the render server notice a client that
went away - when the HTTP client disconnects the route cancels the call, the ``finally``
below closes the socket, and the render server sees EOF and drops the queued job.

Errors become exceptions the routes map to HTTP:
  RenderServerUnavailable  cannot connect / connection lost / garbled reply -> 503
  RenderServerBusy         BUSY (queue full)                               -> 503 + Retry-After
  RenderFailed             ERROR {code, message, field?, allowed?}         -> 403 / 404 / 409 / 422 / 5xx
"""

from __future__ import annotations

import asyncio
import contextlib

from server.protocol import Address, ErrorCode, Message, MsgType, ProtocolError, read_message, write_message


class RenderServerUnavailable(Exception):
    pass


class RenderServerBusy(Exception):
    def __init__(self, message: str, retry_after: int):
        super().__init__(message)
        self.retry_after = retry_after


class RenderFailed(Exception):
    def __init__(self, header: dict):
        super().__init__(header.get("message", "render failed"))
        self.code = header.get("code", ErrorCode.RENDER_ERROR.value)
        self.header = header


class RenderClient:
    def __init__(self, address: Address | str, timeout: float = 120.0, connect_timeout: float = 5.0):
        self.address = Address.parse(address) if isinstance(address, str) else address
        self.timeout = timeout
        self.connect_timeout = connect_timeout

    async def call(self, msg_type: MsgType, header: dict | None = None, timeout: float | None = None) -> Message:
        try:
            reader, writer = await self.address.open(self.connect_timeout)
        except (OSError, asyncio.TimeoutError) as e:
            why = getattr(e, "strerror", None) or type(e).__name__
            raise RenderServerUnavailable(f"render server at {self.address} is not reachable: {why}") from None
        try:
            await write_message(writer, msg_type, header)
            async with asyncio.timeout(timeout or self.timeout):
                m = await read_message(reader)
        except asyncio.TimeoutError:
            raise RenderServerUnavailable(f"render server at {self.address} did not answer within {timeout or self.timeout:g} s") from None
        except (OSError, ProtocolError) as e:
            raise RenderServerUnavailable(f"lost the render server at {self.address}: {e}") from None
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()
        if m is None:
            raise RenderServerUnavailable(f"render server at {self.address} closed the connection without answering")
        return m

    async def render(self, header: dict) -> Message:
        m = await self.call(MsgType.RENDER, header)
        if m.type == MsgType.IMAGE:
            return m
        if m.type == MsgType.BUSY:
            raise RenderServerBusy(m.header.get("message", "render server busy"), int(m.header.get("retry_after", 1)))
        if m.type == MsgType.ERROR:
            raise RenderFailed(m.header)
        raise RenderServerUnavailable(f"unexpected reply {m.type.name} from the render server")

    async def status(self, memory: bool = False) -> dict:
        m = await self.call(MsgType.STATUS, {"memory": memory}, timeout=10.0)
        if m.type != MsgType.STATUS_REPLY:
            raise RenderServerUnavailable(f"unexpected reply {m.type.name} to STATUS")
        return m.header

    async def add_volume(self, name: str) -> dict:
        """ADD_VOLUME: the render server reads stored upload ``name`` into shared memory."""
        m = await self.call(MsgType.ADD_VOLUME, {"name": name})
        if m.type == MsgType.VOLUME_ADDED:
            return m.header
        if m.type == MsgType.ERROR:
            raise RenderFailed(m.header)
        raise RenderServerUnavailable(f"unexpected reply {m.type.name} to ADD_VOLUME")

    async def drop_volume(self, name: str) -> dict:
        m = await self.call(MsgType.DROP_VOLUME, {"name": name}, timeout=30.0)
        if m.type == MsgType.VOLUME_DROPPED:
            return m.header
        if m.type == MsgType.ERROR:
            raise RenderFailed(m.header)
        raise RenderServerUnavailable(f"unexpected reply {m.type.name} to DROP_VOLUME")

    async def quality(self, volume: str, params: dict) -> dict:
        """QUALITY: the calibration table of ``volume`` for a scene (calibrated if needed)."""
        m = await self.call(MsgType.QUALITY, {"volume": volume, "params": params})
        if m.type == MsgType.QUALITY_REPLY:
            return m.header
        if m.type == MsgType.BUSY:
            raise RenderServerBusy(m.header.get("message", "render server busy"), int(m.header.get("retry_after", 1)))
        if m.type == MsgType.ERROR:
            raise RenderFailed(m.header)
        raise RenderServerUnavailable(f"unexpected reply {m.type.name} to QUALITY")

    async def volumes(self) -> list[dict]:
        m = await self.call(MsgType.VOLUMES, {}, timeout=10.0)
        if m.type != MsgType.VOLUMES_REPLY:
            raise RenderServerUnavailable(f"unexpected reply {m.type.name} to VOLUMES")
        return m.header.get("volumes", [])
