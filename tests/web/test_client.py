"""web.client.RenderClient against small asyncio servers that speak the render-server
protocol: connections kept for the next request, a kept connection found closed, calls that
are never sent twice, and cancelled calls that close their connection (the render server's
sign that the client went away).  The real render server's side is in
tests/server/test_render_server.py."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from server.protocol import MsgType, read_message, write_message
from web.client import POOL_SIZE, RenderClient, RenderServerUnavailable


@contextlib.asynccontextmanager
async def fake_server(tmp_path, answer):
    """A Unix-socket server; ``answer(conn, n, message)`` is awaited for each message and
    returns False to close the connection after it.  Yields its log: one list of message
    types per connection, in the order the connections were accepted."""
    log: list[list[MsgType]] = []

    async def handle(reader, writer):
        seen: list[MsgType] = []
        log.append(seen)
        try:
            while (m := await read_message(reader)) is not None:
                seen.append(m.type)
                if not await answer(writer, len(seen), m):
                    break
        finally:
            writer.close()

    path = str(tmp_path / "fake.sock")
    srv = await asyncio.start_unix_server(handle, path=path)
    try:
        yield path, log
    finally:
        srv.close()


async def _status(writer, n, m):
    await write_message(writer, MsgType.STATUS_REPLY, {"n": n})
    return True


def test_requests_share_one_connection(tmp_path):
    async def go():
        async with fake_server(tmp_path, _status) as (path, log):
            c = RenderClient(path)
            replies = [(await c.status())["n"] for _ in range(5)]
            await c.aclose()
            await asyncio.sleep(0.05)
            return replies, log

    replies, log = asyncio.run(go())
    assert replies == [1, 2, 3, 4, 5]
    assert log == [[MsgType.STATUS] * 5]


def test_concurrent_requests_get_their_own_connections_and_at_most_the_pool_stays(tmp_path):
    async def slow(writer, n, m):
        await asyncio.sleep(0.05)
        return await _status(writer, n, m)

    async def go():
        async with fake_server(tmp_path, slow) as (path, log):
            c = RenderClient(path)
            await asyncio.gather(*(c.status() for _ in range(POOL_SIZE + 4)))
            kept = len(c._idle)
            await asyncio.gather(*(c.status() for _ in range(POOL_SIZE)))
            await c.aclose()
            return kept, log

    kept, log = asyncio.run(go())
    assert kept == POOL_SIZE
    assert len(log) == POOL_SIZE + 4  # the second round reused the kept ones
    assert sum(len(s) for s in log) == 2 * POOL_SIZE + 4


def test_a_kept_connection_closed_by_the_server_is_resent_on_a_new_one(tmp_path):
    """The server answers a connection's first request and hangs up on its second (as a
    render server does that restarted or dropped the idle connection as it arrived): the
    second request is sent again on a new connection.  A kept connection already at EOF is
    not tried at all."""
    async def first_only(writer, n, m):
        return n == 1 and await _status(writer, n, m)

    async def go():
        async with fake_server(tmp_path, first_only) as (path, log):
            c = RenderClient(path)
            r1 = await c.status()
            r2 = await c.status()
            return r1, r2, log

    r1, r2, log = asyncio.run(go())
    assert r1 == r2 == {"n": 1}
    assert log == [[MsgType.STATUS, MsgType.STATUS], [MsgType.STATUS]]


def test_a_kept_connection_at_eof_is_not_tried(tmp_path):
    async def once(writer, n, m):
        await _status(writer, n, m)
        return False  # then closes

    async def go():
        async with fake_server(tmp_path, once) as (path, log):
            c = RenderClient(path)
            await c.status()
            await asyncio.sleep(0.05)  # the close has arrived: the kept connection is at EOF
            await c.status()
            return log

    assert asyncio.run(go()) == [[MsgType.STATUS], [MsgType.STATUS]]


def test_uploads_and_deletions_are_never_resent(tmp_path):
    async def hang_up(writer, n, m):
        return False  # reads the request, answers nothing

    async def go():
        async with fake_server(tmp_path, hang_up) as (path, log):
            c = RenderClient(path)
            with pytest.raises(RenderServerUnavailable, match="without answering"):
                await c.add_volume("x")
            with pytest.raises(RenderServerUnavailable, match="without answering"):
                await c.drop_volume("x")
            return log, len(c._idle)

    log, idle = asyncio.run(go())
    assert log == [[MsgType.ADD_VOLUME], [MsgType.DROP_VOLUME]] and idle == 0


def test_a_render_answered_by_nobody_is_sent_once_more_then_reported(tmp_path):
    """A kept connection that closes without an answer may just have been idle too long on
    the server: one more try on a new connection; a new one that does so is an error."""
    async def hang_up_renders(writer, n, m):
        if m.type == MsgType.STATUS:
            return await _status(writer, n, m)
        return False

    async def go():
        async with fake_server(tmp_path, hang_up_renders) as (path, log):
            c = RenderClient(path)
            await c.status()
            with pytest.raises(RenderServerUnavailable, match="without answering"):
                await c.render({"volume": "v"})
            return log

    log = asyncio.run(go())
    assert log == [[MsgType.STATUS, MsgType.RENDER], [MsgType.RENDER]]


def test_a_cancelled_call_closes_its_connection(tmp_path):
    """The route cancels the call when its HTTP client leaves: the render server must see
    EOF on that connection (it drops the job), and the connection is not kept."""
    async def go():
        seen = asyncio.get_running_loop().create_future()

        async def handle(reader, writer):
            m = await read_message(reader)
            seen.set_result((m.type, await reader.read(1)))  # b"": the client closed its end
            writer.close()

        path = str(tmp_path / "fake.sock")
        srv = await asyncio.start_unix_server(handle, path=path)
        try:
            c = RenderClient(path)
            call = asyncio.ensure_future(c.render({"volume": "v"}))
            await asyncio.sleep(0.05)
            call.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await call
            return await asyncio.wait_for(seen, 5), len(c._idle)
        finally:
            srv.close()

    assert asyncio.run(go()) == ((MsgType.RENDER, b""), 0)
