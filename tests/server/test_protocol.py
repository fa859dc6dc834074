"""The render-server wire protocol: framing, versioning, limits, both reader flavours."""

from __future__ import annotations

import asyncio
import socket
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server import protocol as p
from server.protocol import Address, MsgType, ProtocolError


def _stream(data: bytes) -> asyncio.StreamReader:
    r = asyncio.StreamReader()
    r.feed_data(data)
    r.feed_eof()
    return r


def _read_all_async(data: bytes) -> list:
    async def go():
        r = _stream(data)
        out = []
        while (m := await p.read_message(r)) is not None:
            out.append(m)
        return out

    return asyncio.run(go())


def test_prefix_layout_is_fixed():
    frame = p.pack(MsgType.RENDER, {"a": 1}, b"xyz")
    assert frame[:4] == b"PWRS"
    magic, version, mtype, flags, hlen, plen = struct.unpack("!4sBBHII", frame[:16])
    assert (version, mtype, flags, plen) == (1, MsgType.RENDER, 0, 3)
    assert hlen == len(b'{"a":1}') and frame[16:16 + hlen] == b'{"a":1}' and frame.endswith(b"xyz")
    whole = b"".join(p.frames(MsgType.IMAGE, {"k": "v"}, b"\x00\x01\x02"))
    assert struct.unpack("!I", whole[12:16])[0] == 3 and whole.endswith(b"\x00\x01\x02")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**53, 2**53) | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(list(MsgType)), st.dictionaries(st.text(max_size=10), json_values, max_size=5), st.binary(max_size=300))
def test_roundtrip_sync_async_and_decode_agree(mtype, header, payload):
    data = b"".join(p.frames(mtype, header, payload))
    m = p.decode(data)
    assert (m.type, m.header, m.payload) == (mtype, header, payload)
    [a] = _read_all_async(data)
    assert (a.type, a.header, a.payload) == (mtype, header, payload)
    s1, s2 = socket.socketpair()
    with s1, s2:
        s1.sendall(data)
        s1.shutdown(socket.SHUT_WR)
        b = p.recv_message(s2)
        assert (b.type, b.header, b.payload) == (mtype, header, payload)
        assert p.recv_message(s2) is None  # clean EOF between frames


def test_several_frames_in_one_stream():
    data = p.pack(MsgType.STATUS, {}) + b"".join(p.frames(MsgType.IMAGE, {"n": 2}, b"img")) + p.pack(MsgType.BUSY, {"retry_after": 3})
    ms = _read_all_async(data)
    assert [m.type for m in ms] == [MsgType.STATUS, MsgType.IMAGE, MsgType.BUSY]
    assert ms[1].payload == b"img" and ms[2].header == {"retry_after": 3}


@pytest.mark.parametrize(
    "data, words",
    [
        (b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", "bad magic"),
        (struct.pack("!4sBBHII", b"PWRS", 2, 1, 0, 2, 0) + b"{}", "version 2"),
        (struct.pack("!4sBBHII", b"PWRS", 1, 99, 0, 2, 0) + b"{}", "unknown message type 99"),
        (struct.pack("!4sBBHII", b"PWRS", 1, 1, 0, p.MAX_HEADER + 1, 0), "header length"),
        (struct.pack("!4sBBHII", b"PWRS", 1, 1, 0, 0, p.MAX_PAYLOAD + 1), "payload length"),
        (struct.pack("!4sBBHII", b"PWRS", 1, 1, 0, 5, 0) + b"[1,2]", "JSON object"),
        (struct.pack("!4sBBHII", b"PWRS", 1, 1, 0, 4, 0) + b"{no}", "not JSON"),
        (b"PWRS\x01", "truncated prefix"),
        (struct.pack("!4sBBHII", b"PWRS", 1, 1, 0, 10, 0) + b"{}", "closed inside a frame"),
    ],
)
def test_bad_frames_are_protocol_errors(data, words):
    with pytest.raises(ProtocolError, match=words):
        _read_all_async(data)


def test_version_mismatch_has_its_own_code():
    data = struct.pack("!4sBBHII", b"PWRS", 7, 1, 0, 2, 0) + b"{}"
    with pytest.raises(ProtocolError) as e:
        _read_all_async(data)
    assert e.value.code == "version"


def test_header_must_be_json_serialisable_without_nan():
    with pytest.raises(ValueError):
        p.pack(MsgType.RENDER, {"rx": float("nan")})


def test_addresses():
    assert Address.parse("/run/x.sock").path == "/run/x.sock"
    assert Address.parse("unix:rel.sock").path == "rel.sock"
    a = Address.parse("tcp:127.0.0.1:9000")
    assert (a.host, a.port, str(a)) == ("127.0.0.1", 9000, "tcp:127.0.0.1:9000")
    assert Address.parse("127.0.0.1:9001").port == 9001
    with pytest.raises(ValueError, match="loopback"):
        Address.parse("tcp:10.0.0.1:9000")
