"""GET /api/v1/turntable against the real stack: a looping GIF of N frames, each a render of
the view turned by 360 i / N about the axis; the frame bound is a 422 naming it; progress."""

from __future__ import annotations

import io
import threading
import typing

import httpx
import numpy as np
from PIL import Image, ImageSequence

from server.testing import wait_until
from web.api.routes.turntable import MAX_FRAMES


def test_turntable_is_a_looping_gif_of_n_frames_of_the_turning_view(stack):
    _, web = stack
    base = {"volume": "mri_head", "rx": 90, "size": 64}
    r = httpx.get(f"{web.url}/api/v1/turntable", params={**base, "frames": 8, "axis": "z"}, timeout=300)
    assert r.status_code == 200 and r.headers["content-type"] == "image/gif"
    gif = Image.open(io.BytesIO(r.content))
    assert gif.n_frames == 8 and gif.info.get("loop") == 0
    frames = [np.asarray(f.convert("L"), dtype=np.int16) for f in ImageSequence.Iterator(gif)]
    # frame 2 is the render at rz = 90 (360 * 2 / 8): the same picture as the render API's
    # (a turntable's default framing is fit=sphere: one box for all angles)
    ref = httpx.get(f"{web.url}/api/v1/render", params={**base, "rz": 90.0, "fit": "sphere"}, timeout=120)
    want = np.asarray(Image.open(io.BytesIO(ref.content)).convert("L"), dtype=np.int16)
    assert frames[2].shape == want.shape and np.abs(frames[2] - want).max() <= 1  # exact grey palette
    assert np.abs(frames[0] - frames[2]).mean() > 1  # and it turns


def test_extent_frames_are_centred_on_one_canvas():
    from web.api.routes.turntable import assemble_gif

    def png(w, h):
        buf = io.BytesIO()
        Image.new("L", (w, h), 200).save(buf, "PNG")
        return buf.getvalue()

    gif = Image.open(io.BytesIO(assemble_gif([png(10, 6), png(6, 10)], 50)))
    assert gif.size == (10, 10) and gif.n_frames == 2
    gif.seek(1)
    f = np.asarray(gif.convert("L"))
    assert (f[:, 2:8] == 200).all() and (f[:, :2] == 0).all() and (f[:, 8:] == 0).all()


def test_frames_out_of_range_is_a_422_naming_the_field_and_its_range_like_size(stack):
    _, web = stack
    size = httpx.get(f"{web.url}/api/v1/render", params={"size": 99999}, timeout=30)
    for frames in (MAX_FRAMES + 1, 1):
        r = httpx.get(f"{web.url}/api/v1/turntable", params={"frames": frames}, timeout=30)
        assert r.status_code == size.status_code == 422, r.text
        item = r.json()["detail"][0]
        assert item["field"] == "frames" and item["allowed"] == {"min": 2, "max": MAX_FRAMES, "min_exclusive": False}
        assert set(item) == set(size.json()["detail"][0]) and "frames" in r.json()["message"]
    r = httpx.get(f"{web.url}/api/v1/turntable", params={"frames": 4, "axis": "w"}, timeout=30)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "axis"


def test_turntable_fit_is_the_registry_field_with_its_own_default():
    from renderer.view import FITS
    from web.api.routes.turntable import TurntableQuery
    from web.models import RenderRequest

    f = TurntableQuery.model_fields["fit"]
    assert f.annotation is RenderRequest.model_fields["fit"].annotation and typing.get_args(f.annotation) == FITS
    assert f.default == "sphere"


def test_progress_counts_the_frames_of_a_job(stack):
    _, web = stack
    result = {}
    t = threading.Thread(target=lambda: result.update(r=httpx.get(
        f"{web.url}/api/v1/turntable", params={"frames": 6, "size": 32, "job": "abc-1"}, timeout=300)))
    t.start()
    wait_until(lambda: httpx.get(f"{web.url}/api/v1/turntable/progress/abc-1", timeout=10).status_code == 200, 60,
               "the job to start")
    t.join(300)
    p = httpx.get(f"{web.url}/api/v1/turntable/progress/abc-1", timeout=10).json()
    assert p == {"job": "abc-1", "done": 6, "frames": 6, "finished": True}
    assert result["r"].status_code == 200 and result["r"].headers["X-Turntable-Job"] == "abc-1"
    assert httpx.get(f"{web.url}/api/v1/turntable/progress/nope", timeout=10).status_code == 404


def test_a_job_id_is_one_clients_and_the_progress_table_is_bounded():
    from web.api.routes.turntable import TurntableJobs

    jobs = TurntableJobs()
    a = jobs.start("same", 4)
    assert a is not None and jobs.start("same", 4) is None  # a second client with a running job's id: refused
    a[2] = 0.0  # finished
    assert jobs.start("same", 6) == [0, 6, None]  # a finished id may be reused
    for i in range(TurntableJobs.MAX_JOBS + 10):
        jobs.start(f"j{i}", 2)
    assert len(jobs.table) == TurntableJobs.MAX_JOBS and jobs.get("j0") is None
    assert jobs.get(f"j{TurntableJobs.MAX_JOBS + 9}") == [0, 2, None]


def test_without_a_job_id_the_server_names_a_uuid4(stack):
    import uuid

    _, web = stack
    r = httpx.get(f"{web.url}/api/v1/turntable", params={"frames": 2, "size": 16, "volume": "ball32"}, timeout=300)
    assert r.status_code == 200 and uuid.UUID(r.headers["X-Turntable-Job"]).version == 4
    p = httpx.get(f"{web.url}/api/v1/turntable/progress/{r.headers['X-Turntable-Job']}", timeout=10).json()
    assert p["done"] == 2 and p["finished"]
