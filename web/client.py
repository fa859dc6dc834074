"""The web tier's asynchronous client of the render server (asyncio streams).

Connections are kept for the next request (a few, :data:`POOL_SIZE`, for at most
:data:`IDLE_S` idle): opening a Unix-socket connection and having the render server accept
it took 0.3-0.4 ms of every render's path through the web tier (docs/performance.md).  A
connection still belongs to one request at a time, and that is what lets the render server
notice a client that went away: when the HTTP client disconnects the route cancels the
call, the ``finally`` below closes that socket instead of returning it, and the render
server sees EOF and drops the queued job.  A kept connection the render server has closed
meanwhile (it restarted, or found it idle too long) fails before any byte of an answer;
such a call is sent once more on a new connection.  Uploads and deletions
(ADD_VOLUME / DROP_VOLUME) change state, so they always get a connection of their own
and are never re-sent.

Errors become exceptions the routes map to HTTP:
  RenderServerUnavailable  cannot connect / connection lost / garbled reply -> 503
  RenderServerBusy         BUSY (queue full)                               -> 503 + Retry-After
  RenderFailed             ERROR {code, message, field?, allowed?}         -> 403 / 404 / 409 / 422 / 5xx
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from server.protocol import Address, ErrorCode, Message, MsgType, ProtocolError, read_message, write_message


#: Idle connections kept, and the seconds one may stay idle (under the render server's
#: server.render_server.KEEPALIVE_S).
POOL_SIZE = 16
IDLE_S = 60.0
#: Requests that may be sent again on a new connection when a kept one turns out closed.
_RESENDABLE = frozenset({MsgType.RENDER, MsgType.QUALITY, MsgType.STATUS, MsgType.VOLUMES})


class _Stale(Exception):
    """A kept connection that was closed before any byte of the answer came back."""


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
        self._idle: list[tuple[asyncio.StreamReader, asyncio.StreamWriter, float]] = []

    async def call(self, msg_type: MsgType, header: dict | None = None, timeout: float | None = None) -> Message:
        if msg_type in _RESENDABLE:
            kept = self._kept()
            if kept is not None:
                try:
                    return await self._exchange(*kept, msg_type, header, timeout, stale_ok=True)
                except _Stale:
                    pass  # closed by the render server meanwhile: once more, on a new connection
        reader, writer = await self._open()
        return await self._exchange(reader, writer, msg_type, header, timeout, keep=msg_type in _RESENDABLE)

    async def _open(self):
        try:
            return await self.address.open(self.connect_timeout)
        except (OSError, asyncio.TimeoutError) as e:
            why = getattr(e, "strerror", None) or type(e).__name__
            raise RenderServerUnavailable(f"render server at {self.address} is not reachable: {why}") from None

    def _kept(self):
        """The most recently used idle connection that is still open, or None."""
        now = time.monotonic()
        while self._idle:
            reader, writer, since = self._idle.pop()
            if reader.at_eof() or writer.is_closing() or now - since > IDLE_S:
                writer.close()
                continue
            return reader, writer
        return None

    async def _exchange(self, reader, writer, msg_type: MsgType, header, timeout, stale_ok: bool = False,
                        keep: bool = True) -> Message:
        """One request and its answer on this connection; the connection is kept for the
        next request only after a complete answer (a cancelled or failed call closes it)."""
        kept = False
        try:
            try:
                await write_message(writer, msg_type, header)
                async with asyncio.timeout(timeout or self.timeout):
                    m = await read_message(reader)
            except asyncio.TimeoutError:
                raise RenderServerUnavailable(f"render server at {self.address} did not answer within {timeout or self.timeout:g} s") from None
            except (OSError, ProtocolError) as e:
                if stale_ok and isinstance(e, (ConnectionResetError, BrokenPipeError)):
                    raise _Stale from None
                raise RenderServerUnavailable(f"lost the render server at {self.address}: {e}") from None
            if m is None:
                if stale_ok:
                    raise _Stale
                raise RenderServerUnavailable(f"render server at {self.address} closed the connection without answering")
            if keep and len(self._idle) < POOL_SIZE:
                self._idle.append((reader, writer, time.monotonic()))
                kept = True
            return m
        finally:
            if not kept:
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()

    async def aclose(self) -> None:
        """Close the idle connections (the app's shutdown)."""
        while self._idle:
            _, writer, _ = self._idle.pop()
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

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
