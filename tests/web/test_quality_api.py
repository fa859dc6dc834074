"""quality=auto through the real service (issue 6): the render server calibrates a scene once
(renderer.quality.calibrate in a worker, cached in the parent), GET /api/v1/quality/{volume}
exposes the table, a larger budget never yields a less accurate X-Quality, an impossible
budget gets the fastest setting and says so, the chosen setting really is what is rendered,
concurrent first requests share one calibration, and every misuse is a 422.

Calibration is kept cheap: PERMWEB_CALIBRATION_FRAMES=1, PERMWEB_CALIBRATION_ANGLES=1 (each
of the 10 candidates: one warm-up + one timed frame at one angle, plus the reference).
Timings are never asserted, only the choices the server derives from its own table."""

from __future__ import annotations

import asyncio
import io

import httpx
import numpy as np
import pytest

from renderer import quality
from renderer.phantoms import sphere
from server.scene import calibration_from_json
from server.testing import running_stack

ENV = {"PERMWEB_CALIBRATION_FRAMES": "1", "PERMWEB_CALIBRATION_ANGLES": "1"}
SCENE = {"volume": "mri_head", "tf": "mri_head"}


@pytest.fixture(scope="module")
def q_stack(tmp_path_factory):
    with running_stack(tmp_path_factory.mktemp("quality"), ["mri_head"], workers=2, queue_length=8, extra_env=ENV) as s:
        yield s


def table(web, volume="mri_head", **scene):
    r = httpx.get(web.url + f"/api/v1/quality/{volume}", params=scene, timeout=900)
    assert r.status_code == 200, r.text
    return r.json()


def auto(web, budget, method="GET", **q):
    q = {**SCENE, "quality": "auto", "budget_ms": budget, "size": 96, **q}
    if method == "GET":
        return httpx.get(web.url + "/api/v1/render", params=q, timeout=900)
    return httpx.post(web.url + "/api/v1/render", json=q, timeout=900)


def errors_by_label(tab) -> dict:
    return {p["label"]: p["error"] for p in tab["points"]}


def test_the_table_is_calibrated_once_and_then_cached(q_stack):
    rs, web = q_stack
    first = table(web, tf="mri_head")
    assert first["cached"] is False and first["frames"] == 1 and len(first["angles"]) == 1
    assert len(first["points"]) == len(quality.CANDIDATES) and first["scene"]["tf"] == "mri_head"
    errs = errors_by_label(first)
    assert errs[first["reference"]] == 0.0 and all(e >= 0 for e in errs.values())
    front = [p for p in first["points"] if p["frontier"]]
    assert [p["label"] for p in sorted(front, key=lambda p: p["ms"])] == first["frontier"]
    fms = [next(p for p in front if p["label"] == lab) for lab in first["frontier"]]
    assert all(a["ms"] <= b["ms"] and a["error"] > b["error"] for a, b in zip(fms, fms[1:]))  # a Pareto frontier
    again = table(web, tf="mri_head")
    assert again["cached"] is True and again["points"] == first["points"]
    assert rs.status()["calibrations"]["cached"] >= 1


def test_larger_budgets_never_give_a_less_accurate_setting(q_stack):
    rs, web = q_stack
    tab = table(web, tf="mri_head")
    cal = calibration_from_json(tab)
    errs = errors_by_label(tab)
    front_ms = sorted(p.ms for p in cal.frontier)
    budgets = sorted({0.001, *(m * 0.98 for m in front_ms), *(m * 1.02 for m in front_ms), 1e9})
    seen = []
    for b in budgets:
        r = auto(web, b)
        assert r.status_code == 200, r.text
        label, _, note = r.headers["X-Quality"].partition("; ")
        want = quality.choose(cal, b)
        assert label == want.label and (note == "over budget") == (not want.fits), (b, r.headers["X-Quality"])
        assert float(r.headers["X-Render-Ms"]) > 0 and r.headers["X-Calibrated"] == "no"
        assert abs(float(r.headers["X-Quality-Predicted-Ms"]) - want.predicted_ms) < 1e-3
        seen.append(errs[label])
    assert all(a >= b for a, b in zip(seen, seen[1:])), list(zip(budgets, seen))
    assert seen[-1] == 0.0  # an unlimited budget gets the reference itself


def test_an_impossible_budget_gets_the_fastest_setting_and_says_so(q_stack):
    rs, web = q_stack
    tab = table(web, tf="mri_head")
    for method in ("GET", "POST"):
        r = auto(web, 0.001, method)
        assert r.status_code == 200
        assert r.headers["X-Quality"] == tab["frontier"][0] + "; over budget"


def test_auto_renders_exactly_the_chosen_setting(q_stack):
    rs, web = q_stack
    tab = table(web, tf="mri_head")
    for label in (tab["frontier"][0], tab["frontier"][len(tab["frontier"]) // 2]):
        point = next(p for p in tab["points"] if p["label"] == label)
        budget = point["ms"]  # fits exactly; the next frontier point is slower
        r = auto(web, budget, rx=30, ry=-20)
        assert r.headers["X-Quality"] == label
        manual = httpx.get(web.url + "/api/v1/render", params={**SCENE, "rx": 30, "ry": -20, "size": 96, "octree": "auto",
                                                               **point["setting"]}, timeout=300)
        assert manual.status_code == 200 and manual.content == r.content


def test_concurrent_first_requests_of_a_new_scene_share_one_calibration(q_stack):
    rs, web = q_stack
    before = rs.status()["stats"].get("calibrations", 0)

    async def go():
        async with httpx.AsyncClient(base_url=web.url, timeout=900) as c:
            return await asyncio.gather(*[
                c.post("/api/v1/render", json={"volume": "mri_head", "mode": "mip", "quality": "auto", "budget_ms": 40,
                                              "rz": 10.0 * i, "size": 64}) for i in range(3)])

    rs_ = asyncio.run(go())
    assert [r.status_code for r in rs_] == [200, 200, 200]
    assert len({r.headers["X-Quality"] for r in rs_}) == 1
    assert sorted(r.headers["X-Calibrated"] for r in rs_) == ["no", "no", "yes"]
    assert rs.status()["stats"]["calibrations"] == before + 1
    tab = table(web, mode="mip")
    assert tab["cached"] is True and tab["scene"]["mode"] == "mip"
    assert rs_[0].headers["X-Quality"].split(";")[0] == quality.choose(calibration_from_json(tab), 40).label


@pytest.mark.parametrize("method", ["GET", "POST"])
@pytest.mark.parametrize("q, field", [
    ({"quality": "auto", "budget_ms": 0}, "budget_ms"),
    ({"quality": "auto", "budget_ms": -5}, "budget_ms"),
    ({"quality": "auto", "budget_ms": "abc"}, "budget_ms"),
    ({"quality": "auto", "budget_ms": "nan"}, "budget_ms"),
    ({"quality": "auto"}, "budget_ms"),
    ({"quality": "turbo", "budget_ms": 50}, "quality"),
    ({"quality": "manual", "budget_ms": 0}, "budget_ms"),
])
def test_quality_and_budget_validation(q_stack, method, q, field):
    rs, web = q_stack
    body = {**SCENE, **q}
    r = (httpx.get(web.url + "/api/v1/render", params=body, timeout=60) if method == "GET"
         else httpx.post(web.url + "/api/v1/render", json=body, timeout=60))
    assert r.status_code == 422, r.text
    err = next(e for e in r.json()["detail"] if e["field"] == field)
    if field == "quality":
        assert err["allowed"] == ["manual", "auto"]
    assert field in r.json()["message"] and "Traceback" not in r.text


def test_manual_ignores_the_budget_and_sends_no_quality_header(q_stack):
    rs, web = q_stack
    r = httpx.get(web.url + "/api/v1/render", params={**SCENE, "quality": "manual", "budget_ms": 5, "size": 64}, timeout=300)
    assert r.status_code == 200 and "X-Quality" not in r.headers


def test_quality_endpoint_errors(q_stack):
    rs, web = q_stack
    r = httpx.get(web.url + "/api/v1/quality/no_such_volume", timeout=60)
    assert r.status_code == 404 and "mri_head" in r.json()["allowed"]
    r = httpx.get(web.url + "/api/v1/quality/mri_head", params={"mode": "sideways"}, timeout=60)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "mode"
    r = httpx.get(web.url + "/api/v1/quality/mri_head", params={"window_center": 40}, timeout=60)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "window_width"


def test_a_deleted_volume_loses_its_calibrations(q_stack):
    rs, web = q_stack
    buf = io.BytesIO()
    np.save(buf, sphere(16)[0])

    def upload():
        r = httpx.post(web.url + "/api/v1/volumes", files=[("name", (None, "tiny")), ("file", ("t.npy", buf.getvalue()))],
                       timeout=120)
        assert r.status_code == 201, r.text

    upload()
    assert table(web, "tiny")["cached"] is False
    assert table(web, "tiny")["cached"] is True
    assert httpx.delete(web.url + "/api/v1/volumes/tiny", timeout=60).status_code == 204
    upload()  # same name, new data: calibrated afresh
    assert table(web, "tiny")["cached"] is False
    assert httpx.delete(web.url + "/api/v1/volumes/tiny", timeout=60).status_code == 204


def test_form_has_the_quality_select_and_budget(q_stack):
    rs, web = q_stack
    page = httpx.get(web.url + "/", timeout=30).text
    assert '<select name="quality"' in page and "<option selected>manual</option>" in page and "<option>auto</option>" in page
    assert 'name="budget_ms"' in page
    js = httpx.get(web.url + "/static/viewer.js", timeout=30).text  # the viewer shows it (HTTP fallback path)
    assert "X-Quality" in js


def test_the_render_server_checks_the_budget_itself(q_stack):
    from server.protocol import MsgType

    rs, web = q_stack
    for bad in (0, -1, "50", None, True):
        m = rs.call(MsgType.RENDER, {"volume": "mri_head", "params": {"tf": "mri_head"}, "format": "png",
                                     "quality": {"budget_ms": bad}})
        assert m.type == MsgType.ERROR and m.header["field"] == "budget_ms", (bad, m.header)
    m = rs.call(MsgType.RENDER, {"volume": "mri_head", "params": {"tf": "mri_head"}, "format": "png", "quality": {"budget_ms": 1e9}})
    assert m.type == MsgType.IMAGE and m.header["quality"]["fits"] and m.header["quality"]["error"] == 0.0
