"""The render-server wire protocol: small, versioned, length-prefixed.

Every message, in both directions (web tier <-> render server, and render server <->
its worker processes), is one frame::

    offset  size  field
    0       4     magic        b"PWRS"
    4       1     version      PROTOCOL_VERSION (1)
    5       1     type         MsgType
    6       2     flags        reserved, 0
    8       4     header_len   bytes of the JSON header that follows (UTF-8, an object)
    12      4     payload_len  bytes of the binary payload after the header (may be 0)
    16      ...   JSON header, then payload

All integers are big-endian (network order).  The JSON header carries everything that is
small and structured (render parameters, stage records, error messages); the payload
carries the encoded image (PNG / GIF bytes), so no image is ever base64-inflated.

Why this shape: a fixed 16-byte prefix lets either side read exactly what is needed
(``readexactly`` / ``recv_into``) without a streaming parser; the magic rejects a stray
client (an HTTP request sent to the socket by mistake fails at once with a clear error);
the version byte lets a newer web tier and an older render server refuse each other
politely (an ERROR reply with ``code="version"``) instead of misreading fields; and the
limits below bound what one frame may make the receiver allocate.

Conversation (web tier -> render server), one request at a time per connection, which stays
open for the next one until the client closes it:
  RENDER {volume, params, format, size}       -> IMAGE {stages, render_ms, ...} + image bytes
                                               | BUSY {retry_after, queued}
                                               | ERROR {code, message, [field, allowed]}
  STATUS {}                                    -> STATUS_REPLY {workers, queue, memory, ...}
  VOLUMES {}                                   -> VOLUMES_REPLY {volumes: [...]}
  ADD_VOLUME {name}                            -> VOLUME_ADDED {volume: {...}} | ERROR
      (read the stored upload ``name`` from the data root into shared memory)
  DROP_VOLUME {name}                           -> VOLUME_DROPPED {name} | ERROR
  QUALITY {volume, params}                     -> QUALITY_REPLY {calibration table} | BUSY | ERROR
The client closing its end (or sending anything) while a RENDER is pending means "gone away":
the job is dropped if it has not started, and the connection is closed.
A RENDER header may carry ``quality: {budget_ms}`` (quality=auto, see server/calibrations.py).
Every ERROR / FAIL carries an :class:`ErrorCode`; build them with :func:`error`.

Conversation (render server -> worker), over a socketpair, one job at a time:
  JOB {job: "frame" | "brick" | "calibrate", id, ...}
                                               -> DONE {id, ...} + bytes | FAIL {id, code, message}
  ADD_VOLUME {descriptor}                      -> VOLUME_ADDED {name, [error]}   (map a new block)
  DROP_VOLUME {name}                           -> VOLUME_DROPPED {name}          (unmap it)
  (worker, once after start-up and warm-up)    -> READY {pid, warmup_ms}

Messages 9-14 were added without a version change: a peer that does not know them answers
"unknown message type" and everything else keeps working.
"""

from __future__ import annotations

import asyncio
import enum
import json
import socket
import struct
from dataclasses import dataclass, field

MAGIC = b"PWRS"
PROTOCOL_VERSION = 1
PREFIX = struct.Struct("!4sBBHII")
PREFIX_SIZE = PREFIX.size  # 16

#: Limits of one frame; a prefix announcing more is a protocol error (the receiver does not
#: allocate it).  The payload limit is far above any encoded 2048^2 image.
MAX_HEADER = 1 << 20
MAX_PAYLOAD = 256 << 20


class MsgType(enum.IntEnum):
    # web tier <-> render server
    RENDER = 1
    IMAGE = 2
    BUSY = 3
    ERROR = 4
    STATUS = 5
    STATUS_REPLY = 6
    VOLUMES = 7
    VOLUMES_REPLY = 8
    ADD_VOLUME = 9
    VOLUME_ADDED = 10
    DROP_VOLUME = 11
    VOLUME_DROPPED = 12
    QUALITY = 13
    QUALITY_REPLY = 14
    # render server <-> worker
    JOB = 16
    DONE = 17
    FAIL = 18
    READY = 19


class ErrorCode(str, enum.Enum):
    """The ``code`` of every ERROR (client) and FAIL (worker) reply; web/errors.py maps each
    to an HTTP answer."""

    PROTOCOL = "protocol"  # not a frame of this protocol, or an unexpected message
    VERSION = "version"  # another protocol version
    UNKNOWN_VOLUME = "unknown_volume"  # [allowed]
    VOLUME_DELETED = "volume_deleted"  # deleted while the request waited
    NOT_FOUND = "not_found"  # ADD_VOLUME: nothing stored under the name
    FORBIDDEN = "forbidden"  # DROP_VOLUME of a built-in or --volume volume
    ALREADY_EXISTS = "already_exists"
    BAD_NAME = "bad_name"
    BAD_VOLUME = "bad_volume"  # the file does not read (the reader's message)
    READ_ERROR = "read_error"  # the reader helper failed or died
    NO_DATA_ROOT = "no_data_root"
    BAD_PARAMS = "bad_params"  # [field, allowed]
    BAD_JOB = "bad_job"  # a worker does not run this job type
    TIMEOUT = "timeout"
    WORKER_CRASHED = "worker_crashed"
    SHUTTING_DOWN = "shutting_down"
    GONE = "gone"  # the client went away (nobody reads this reply)
    RENDER_ERROR = "render_error"  # the renderer raised on a valid request


class ProtocolError(Exception):
    """The peer sent something that is not a valid frame of this protocol version."""

    def __init__(self, message: str, code: ErrorCode = ErrorCode.PROTOCOL):
        super().__init__(message)
        self.code = ErrorCode(code)


@dataclass
class Message:
    type: MsgType
    header: dict = field(default_factory=dict)
    payload: bytes = b""


def error_header(code: ErrorCode, message: str, **extra) -> dict:
    """The header of an ERROR / FAIL reply: ``{code, message, [field, allowed, ...]}``."""
    return {"code": ErrorCode(code).value, "message": message, **extra}


def error(code: ErrorCode, message: str, msg_type: MsgType = MsgType.ERROR, **extra) -> Message:
    """An ERROR reply (or, with ``msg_type=MsgType.FAIL``, a worker's failed job)."""
    return Message(msg_type, error_header(code, message, **extra))


def pack(msg_type: MsgType, header: dict | None = None, payload: bytes | bytearray | memoryview = b"") -> bytes:
    """One frame as bytes (prefix + JSON header); the payload is appended (see :func:`frames`)."""
    return b"".join(frames(msg_type, header, payload))


def frames(msg_type: MsgType, header: dict | None = None, payload: bytes | bytearray | memoryview = b"") -> list:
    """The frame as a list of buffers, so a large payload is written without a copy."""
    h = json.dumps(header or {}, separators=(",", ":"), allow_nan=False).encode()
    if len(h) > MAX_HEADER:
        raise ProtocolError(f"header of {len(h)} bytes exceeds {MAX_HEADER}")
    n = len(payload)
    if n > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {n} bytes exceeds {MAX_PAYLOAD}")
    prefix = PREFIX.pack(MAGIC, PROTOCOL_VERSION, int(msg_type), 0, len(h), n)
    return [prefix, h, payload] if n else [prefix, h]


def parse_prefix(prefix: bytes) -> tuple[MsgType, int, int]:
    """(type, header_len, payload_len) of a 16-byte prefix, or ProtocolError."""
    if len(prefix) != PREFIX_SIZE:
        raise ProtocolError(f"truncated prefix: {len(prefix)} of {PREFIX_SIZE} bytes")
    magic, version, mtype, _flags, hlen, plen = PREFIX.unpack(prefix)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}: not a PermWeb render-server frame")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {version} not supported (this side speaks {PROTOCOL_VERSION})", ErrorCode.VERSION)
    try:
        t = MsgType(mtype)
    except ValueError:
        raise ProtocolError(f"unknown message type {mtype}") from None
    if hlen > MAX_HEADER:
        raise ProtocolError(f"header length {hlen} exceeds {MAX_HEADER}")
    if plen > MAX_PAYLOAD:
        raise ProtocolError(f"payload length {plen} exceeds {MAX_PAYLOAD}")
    return t, hlen, plen


def parse_header(raw: bytes) -> dict:
    if not raw:
        return {}
    try:
        h = json.loads(raw.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProtocolError(f"header is not JSON: {e}") from None
    if not isinstance(h, dict):
        raise ProtocolError("header must be a JSON object")
    return h


def decode(buf: bytes) -> Message:
    """Decode exactly one complete frame held in ``buf``."""
    t, hlen, plen = parse_prefix(bytes(buf[:PREFIX_SIZE]))
    if len(buf) != PREFIX_SIZE + hlen + plen:
        raise ProtocolError(f"frame length {len(buf)} does not match its prefix ({PREFIX_SIZE + hlen + plen})")
    return Message(t, parse_header(bytes(buf[PREFIX_SIZE:PREFIX_SIZE + hlen])), bytes(buf[PREFIX_SIZE + hlen:]))


# ---- asyncio streams (render server and web tier) ------------------------------------------


async def read_message(reader: asyncio.StreamReader) -> Message | None:
    """The next frame, or None on a clean EOF before any byte of it; ProtocolError otherwise."""
    try:
        prefix = await reader.readexactly(PREFIX_SIZE)
    except asyncio.IncompleteReadError as e:
        if not e.partial:
            return None
        raise ProtocolError(f"truncated prefix: {len(e.partial)} of {PREFIX_SIZE} bytes") from None
    t, hlen, plen = parse_prefix(prefix)
    try:
        h = await reader.readexactly(hlen) if hlen else b""
        p = await reader.readexactly(plen) if plen else b""
    except asyncio.IncompleteReadError as e:
        raise ProtocolError(f"connection closed inside a frame ({len(e.partial)} bytes of a part read)") from None
    return Message(t, parse_header(h), p)


async def write_message(writer: asyncio.StreamWriter, msg_type: MsgType, header: dict | None = None, payload=b"") -> None:
    writer.writelines(frames(msg_type, header, payload))
    await writer.drain()


# ---- blocking sockets (worker processes, CLI status, tests) ------------------------------


def _recv_exactly(sock: socket.socket, n: int) -> bytes:
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        k = sock.recv_into(view[got:], n - got)
        if k == 0:
            if got == 0:
                raise EOFError
            raise ProtocolError(f"connection closed after {got} of {n} bytes")
        got += k
    return bytes(buf)


def recv_message(sock: socket.socket) -> Message | None:
    """Blocking read of one frame; None on a clean EOF between frames."""
    try:
        prefix = _recv_exactly(sock, PREFIX_SIZE)
    except EOFError:
        return None
    t, hlen, plen = parse_prefix(prefix)
    try:
        h = _recv_exactly(sock, hlen) if hlen else b""
        p = _recv_exactly(sock, plen) if plen else b""
    except EOFError:
        raise ProtocolError("connection closed inside a frame") from None
    return Message(t, parse_header(h), p)


def send_message(sock: socket.socket, msg_type: MsgType, header: dict | None = None, payload=b"") -> None:
    """The frame in one gathered write where the socket takes it whole (one wake-up of the
    reader, not one per part), the rest after it."""
    parts = [memoryview(p).cast("B") for p in frames(msg_type, header, payload)]
    while parts:
        sent = sock.sendmsg(parts)
        while parts and sent >= len(parts[0]):
            sent -= len(parts[0])
            parts.pop(0)
        if sent:
            parts[0] = parts[0][sent:]


# ---- addresses ---------------------------------------------------------------------------


LOOPBACK = ("127.0.0.1", "::1", "localhost")


@dataclass(frozen=True)
class Address:
    """Where the render server listens: a Unix socket path, or a TCP loopback host:port."""

    path: str | None = None
    host: str | None = None
    port: int | None = None

    @classmethod
    def parse(cls, spec: str) -> "Address":
        """``unix:/path``, ``/path`` or ``tcp:127.0.0.1:9000`` / ``127.0.0.1:9000``."""
        if spec.startswith("unix:"):
            return cls(path=spec[5:])
        if spec.startswith("tcp:"):
            spec = spec[4:]
        elif "/" in spec or ":" not in spec:
            return cls(path=spec)
        host, _, port = spec.rpartition(":")
        host = host.strip("[]")
        if host not in LOOPBACK:
            raise ValueError(f"render server TCP address must be loopback (127.0.0.1), got {host!r}")
        return cls(host=host, port=int(port))

    @property
    def is_unix(self) -> bool:
        return self.path is not None

    def __str__(self) -> str:
        return f"unix:{self.path}" if self.is_unix else f"tcp:{self.host}:{self.port}"

    async def open(self, timeout: float = 5.0):
        async with asyncio.timeout(timeout):  # in this task: wait_for would start another one per call
            if self.is_unix:
                return await asyncio.open_unix_connection(self.path, limit=1 << 20)
            return await asyncio.open_connection(self.host, self.port, limit=1 << 20)

    def connect(self, timeout: float = 5.0) -> socket.socket:
        if self.is_unix:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(timeout)
            s.connect(self.path)
            return s
        return socket.create_connection((self.host, self.port), timeout=timeout)


def request(address: Address, msg_type: MsgType, header: dict | None = None, timeout: float = 30.0) -> Message:
    """Blocking one-shot request (CLI ``permweb status``, health checks, tests)."""
    with address.connect(timeout) as s:
        s.settimeout(timeout)
        send_message(s, msg_type, header)
        m = recv_message(s)
    if m is None:
        raise ProtocolError("render server closed the connection without a reply")
    return m
