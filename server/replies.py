"""What a finished job sends back, built and read in one place.

* :func:`frame_header` - the DONE header of a frame: the worker's whole-frame job and the
  render server's merge of bricks both answer with it, so the web tier sees one shape
  (``render_ms``, ``stages``, ``native_shape``, ``bytes`` ...) whichever way it was made.
* :func:`encode_brick` / :func:`decode_brick` - a brick job's reply: the header names the
  subframe's window and record, the payload is ``acc`` (float32 [rows, cols, C], C order)
  followed by ``zfirst`` (int32 [rows, cols]).  The worker encodes, the parent decodes.
"""

from __future__ import annotations

import os

import numpy as np


def frame_header(job: str, *, threads: int, render_ms: float, frame_ms: float, encode_ms: float, stages: list,
                 image_shape, grey: bool, fmt: str, nbytes: int, **extra) -> dict:
    """The DONE header of one encoded frame; ``stages`` are renderer Stage records (ms)."""
    return {
        **({"id": extra.pop("id")} if "id" in extra else {}),
        "job": job,
        "pid": os.getpid(),
        "threads": threads,
        "render_ms": round(render_ms, 3),
        "frame_ms": round(frame_ms, 3),
        "encode_ms": round(encode_ms, 3),
        "stages": [dict(vars(s)) for s in stages],  # flat records: no deep copy (dataclasses.asdict)
        "stages_header": ", ".join(f"{s.name}={s.status}" for s in stages),
        "native_shape": list(image_shape[:2]),
        "grey": bool(grey),
        "format": fmt,
        "bytes": nbytes,
        **extra,
    }


def encode_brick(part, grid, **header) -> tuple[dict, bytes]:
    """A rendered renderer.bricks.Part as (reply header, payload); ``header`` adds id, threads, ..."""
    sub = part.subframe
    acc = np.ascontiguousarray(sub.acc, dtype=np.float32)
    zf = np.ascontiguousarray(sub.zfirst, dtype=np.int32)
    h = {**header, "pid": os.getpid(), "index": part.index, "grid": list(grid), "row0": int(sub.row0),
         "col0": int(sub.col0), "acc_shape": list(acc.shape), "owned": int(sub.owned), "visited": int(sub.visited),
         "stages": [dict(vars(s)) for s in part.stages], "ms": round(part.ms, 3), "grey": bool(part.grey)}
    return h, acc.tobytes() + zf.tobytes()


def decode_brick(header: dict, payload: bytes):
    """The renderer.bricks.Part of :func:`encode_brick`'s (header, payload) (arrays view the payload)."""
    from renderer import bricks
    from renderer.pipeline import Stage
    from renderer.warp import Subframe

    rows, cols, ch = header["acc_shape"]
    n_acc = rows * cols * ch * 4
    acc = np.frombuffer(payload, np.float32, rows * cols * ch).reshape(rows, cols, ch)
    zf = np.frombuffer(payload, np.int32, rows * cols, offset=n_acc).reshape(rows, cols)
    sub = Subframe(acc, zf, header["row0"], header["col0"], header["owned"], header["visited"])
    return bricks.Part(header["index"], sub, [Stage(**st) for st in header["stages"]], header["ms"], header["grey"])
