"""server.replies: the one frame header, and the brick codec round trip."""

from __future__ import annotations

import os

import numpy as np

from renderer import bricks
from renderer.phantoms import sphere
from renderer.pipeline import RenderParams, Stage, render
from renderer.volume import Volume
from server.replies import decode_brick, encode_brick, frame_header


def test_frame_header_fields():
    st = [Stage("gradient", "skipped", 0.0, "no shading"), Stage("warp_composite", "ran", 2.5, "")]
    h = frame_header("frame", id=7, threads=2, render_ms=3.14159, frame_ms=3.2, encode_ms=0.5, stages=st,
                     image_shape=(40, 50, 4), grey=True, fmt="png", nbytes=123, extra=1)
    assert h["id"] == 7 and h["job"] == "frame" and h["pid"] == os.getpid() and h["threads"] == 2
    assert h["render_ms"] == 3.142 and h["native_shape"] == [40, 50] and h["bytes"] == 123 and h["extra"] == 1
    assert h["stages_header"] == "gradient=skipped, warp_composite=ran" and h["stages"][1]["ms"] == 2.5


def test_a_brick_survives_the_wire_and_merges_to_the_same_image():
    vol = Volume(sphere(24)[0], name="ball")
    params = RenderParams(rx=20.0, ry=30.0, ert=1.0)
    tasks = bricks.plan(vol, params, 2, estimate_cost=False)
    parts = [bricks.render_part(vol, t) for t in tasks]
    back = []
    for part, task in zip(parts, tasks):
        header, payload = encode_brick(part, task.grid, id=1, job="brick", threads=1)
        assert header["job"] == "brick" and header["grid"] == list(task.grid)
        q = decode_brick(header, payload)
        assert q.index == part.index and q.grey == part.grey
        assert np.array_equal(q.subframe.acc, part.subframe.acc) and np.array_equal(q.subframe.zfirst, part.subframe.zfirst)
        assert (q.subframe.row0, q.subframe.col0) == (part.subframe.row0, part.subframe.col0)
        assert [s.name for s in q.stages] == [s.name for s in part.stages]
        back.append(q)
    image = bricks.finish(vol, params, bricks.merge(back, params, tuple(tasks[0].grid)))
    assert np.abs(image - render(vol, params).image).max() <= 1e-6
