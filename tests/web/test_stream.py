"""WebSocket /api/v1/stream against the real stack (render server + uvicorn): frames, errors
naming the field, newest view wins, drafts, JPEG / WebP; and zoom/fit in API and form."""

from __future__ import annotations

import io
import json
import threading
import time

import httpx
import pytest
from PIL import Image

from server.testing import SLOW, wait_until
from tests.conftest import importable, require
from web.stream import DRAFT_RULE_LABEL



@pytest.fixture(scope="module", autouse=True)
def _websockets_available():
    """A dependency of the project (pyproject); missing it fails under CI=true (tests.conftest.require)."""
    require(importable("websockets.sync.client"), "the websockets package", ".venv/bin/pip install -e .")


def _ws(web):
    from websockets.sync.client import connect

    return connect(web.url.replace("http://", "ws://") + "/api/v1/stream", max_size=2 ** 24,
                                   open_timeout=30)


def _next(ws, timeout=300.0):
    """The next server message: (meta, image bytes or None)."""
    meta = json.loads(ws.recv(timeout))
    data = ws.recv(timeout) if meta["type"] == "frame" else None
    return meta, data


def test_a_view_gets_a_frame_with_its_metadata(stack):
    _, web = stack
    with _ws(web) as ws:
        ws.send(json.dumps({"seq": 3, "rx": 90, "size": 128}))
        meta, data = _next(ws)
    assert meta["type"] == "frame" and meta["seq"] == 3 and meta["quality"] == "full" and meta["setting"] == "as given"
    assert meta["render_ms"] > 0 and "warp_composite=ran" in meta["stages"]
    img = Image.open(io.BytesIO(data))
    assert img.format == "PNG" and max(img.size) == 128 and meta["bytes"] == len(data)


@pytest.mark.parametrize("message, field", [({"seq": 1, "zoom": 100}, "zoom"), ({"seq": 1, "fit": "cover"}, "fit"),
                                            ({"seq": 1, "rotx": 3}, "rotx"), ({"seq": 1, "format": "bmp"}, "format"),
                                            ({"seq": 1, "window_center": 3}, "window_width"),
                                            ({"seq": 1, "volume": "nope"}, "volume")])
def test_a_bad_view_is_an_error_naming_the_field_and_the_session_goes_on(stack, message, field):
    _, web = stack
    with _ws(web) as ws:
        ws.send(json.dumps(message))
        meta, _ = _next(ws)
        assert meta["type"] in ("error", "failed") and meta["seq"] == 1, meta
        named = [d.get("field") for d in meta["detail"]] if meta["type"] == "error" else [meta.get("field")]
        assert field in named, meta
        ws.send(json.dumps({"seq": 2, "size": 32}))
        meta, data = _next(ws)
        assert meta["type"] == "frame" and meta["seq"] == 2 and data


def test_a_binary_message_is_an_error_and_the_session_goes_on(stack):
    _, web = stack
    with _ws(web) as ws:
        ws.send(b"\x00\x01 not a view")
        meta, _ = _next(ws)
        assert meta["type"] == "error" and meta["seq"] is None and "binary" in meta["message"], meta
        ws.send(json.dumps({"seq": 1, "size": 32}))
        meta, data = _next(ws)
        assert meta["type"] == "frame" and meta["seq"] == 1 and data


def test_newest_view_wins_and_superseded_views_are_dropped(stack):
    """While a slow frame renders, ten views arrive: only the last is rendered, in order."""
    rs, web = stack
    with _ws(web) as ws:
        # a background calibration (another test's full frames start them) would make a worker busy too
        wait_until(lambda: rs.status()["calibrations"]["running"] == 0, 300, "earlier calibrations to end")
        ws.send(json.dumps({"seq": 1, **SLOW, "size": 64, "calibrate": False}))
        wait_until(lambda: any(w["state"] == "busy" for w in rs.status()["workers"]), 60, "the slow frame to start")
        for s in range(2, 12):
            ws.send(json.dumps({"seq": s, "ry": 3 * s, "size": 64}))
        first, _ = _next(ws)
        last, _ = _next(ws)
        assert (first["seq"], last["seq"]) == (1, 11)
        assert last["dropped"] == 9 and last["rendered"] == 2 and last["received"] == 11
        ws.send(json.dumps({"seq": 5, "size": 32}))  # stale: below an accepted seq
        ws.send(json.dumps({"seq": 12, "size": 32}))
        nxt, _ = _next(ws)
        assert nxt["seq"] == 12 and nxt["dropped"] == 10


@pytest.mark.parametrize("fmt, pil", [("jpeg", "JPEG"), ("webp", "WEBP")])
def test_jpeg_and_webp_on_request(stack, fmt, pil):
    _, web = stack
    with _ws(web) as ws:
        ws.send(json.dumps({"seq": 1, "format": fmt, "tf": "mri_head", "size": 96}))
        meta, data = _next(ws)
    assert meta["format"] == fmt and Image.open(io.BytesIO(data)).format == pil


def test_draft_is_the_cheap_rule_until_the_table_exists_then_calibrated(stack, phantom_path):
    """Drafts use zoh + half sampling at native size (a quarter of the pixels); once the
    background calibration of the scene is done they come from the quality=auto table."""
    _, web = stack
    vol = "ball32"
    with _ws(web) as ws:
        ws.send(json.dumps({"seq": 1, "volume": vol, "draft": True, "tf": "grey"}))
        draft, _ = _next(ws)
        ws.send(json.dumps({"seq": 2, "volume": vol, "tf": "grey"}))
        full, _ = _next(ws)
        assert draft["quality"] == "draft" and draft["setting"] == DRAFT_RULE_LABEL and full["quality"] == "full"
        assert draft["native"][0] * 2 <= full["native"][0] + 2
        # the table (calibrated in the background on one worker) is ready within its timeout
        q = httpx.get(f"{web.url}/api/v1/quality/{vol}", params={"tf": "grey"}, timeout=300)
        assert q.status_code == 200
        seq = iter(range(3, 10 ** 6))

        def calibrated_draft():
            # a full frame asks for the table (ignored while another calibration of this web tier runs)
            ws.send(json.dumps({"seq": next(seq), "volume": vol, "tf": "grey", "size": 16}))
            _next(ws)
            ws.send(json.dumps({"seq": next(seq), "volume": vol, "draft": True, "tf": "grey"}))
            meta, _ = _next(ws)
            return meta if meta["quality"] == "draft" and meta["setting"] != DRAFT_RULE_LABEL else None

        meta = wait_until(calibrated_draft, 60, "a draft from the calibration table", interval=0.1)
        assert meta["render_ms"] > 0


def test_a_custom_points_scene_gets_its_table_too(stack):
    """The opacity slider's scenes carry control points, not a preset: a full frame of such
    a scene calibrates it in the background like a preset's, and its drafts then come from
    the table (a helper's slider runs had suggested they never did; this holds it)."""
    _, web = stack
    tf = [[0.0, 0.0, 0.0, 0.0, 0.0], [0.4, 0.9, 0.7, 0.5, 0.05], [1.0, 1.0, 1.0, 1.0, 0.45]]
    scene = {"volume": "ball32", "tf": tf, "shininess": 7.0}
    seq = iter(range(1, 10 ** 6))
    with _ws(web) as ws:
        def calibrated_draft():
            ws.send(json.dumps({"seq": next(seq), **scene, "size": 16}))  # asks for the table (one at a time)
            _next(ws)
            ws.send(json.dumps({"seq": next(seq), **scene, "draft": True}))
            meta, _ = _next(ws)
            assert meta["type"] == "frame", meta
            return meta if meta["setting"] != DRAFT_RULE_LABEL else None

        meta = wait_until(calibrated_draft, 300, "a custom-points draft from the calibration table", interval=0.2)
    assert meta["quality"] == "draft" and meta["render_ms"] > 0


def _scene(i: int) -> dict:
    """A new scene per ``i``, as each value of a dragged slider makes one (a preset tf and
    its own shininess)."""
    return {"tf": "grey", "shininess": 2.0 + i}


def test_slider_drafts_start_no_calibration_and_full_frames_one_at_a_time(stack):
    """A dragged opacity slider sends a new tf (a new scene) per value: its drafts start no
    background calibration; a burst of full frames of new scenes calibrates one (the first;
    the others are not queued), so the render server ends with exactly one new table."""
    rs, web = stack
    vol = "ball32"
    wait_until(lambda: rs.status()["calibrations"]["running"] == 0, 300, "earlier calibrations to end")
    cached = rs.status()["calibrations"]["cached"]
    most, stop = [0], threading.Event()

    def watch():
        while not stop.is_set():
            most[0] = max(most[0], rs.status()["calibrations"]["running"])
            time.sleep(0.01)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        with _ws(web) as ws:
            for i in range(12):
                ws.send(json.dumps({"seq": i + 1, "volume": vol, "draft": True, **_scene(i)}))
                meta, _ = _next(ws)
                assert meta["type"] == "frame" and meta["setting"] == DRAFT_RULE_LABEL, meta
            for i in range(12):  # full frames of new scenes, sent at once
                ws.send(json.dumps({"seq": 100 + i, "volume": vol, "size": 16, **_scene(100 + i)}))
            while _next(ws)[0]["seq"] != 111:
                pass
        wait_until(lambda: rs.status()["calibrations"]["cached"] > cached, 300, "the burst's calibration")
        wait_until(lambda: rs.status()["calibrations"]["running"] == 0, 300, "the calibration to end")
        time.sleep(1.0)  # anything else the web tier had started would be queued or running by now
    finally:
        stop.set()
        watcher.join()
    st = rs.status()["calibrations"]
    assert most[0] <= 1 and st["running"] == 0 and st["cached"] == cached + 1, (most, cached, st)
