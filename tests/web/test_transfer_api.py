"""Custom transfer functions (POST only) and window/level (API, form, CLI) through the real
web tier and render server: the image equals the in-process render with the same
TransferFunction, the CLI's window flags give the API's bytes, and every misuse is a 422
that names the field (and the row)."""

from __future__ import annotations

import subprocess
import sys

import httpx
import pytest

from renderer.image import encode
from renderer.pipeline import RenderParams, render
from renderer.transfer import custom, window_ramp
from server.scene import WINDOW_AMAX
from server.volumes import load_volume

POINTS = [[0, 0, 0, 0, 0], [60, 0.9, 0.4, 0.3, 0.0], [120, 1.0, 0.8, 0.6, 0.3], [255, 1, 1, 1, 0.8]]


def _render(web, method, timeout=300, **q):
    if method == "GET":
        return httpx.get(web.url + "/api/v1/render", params=q, timeout=timeout)
    return httpx.post(web.url + "/api/v1/render", json=q, timeout=timeout)


def _field_errors(r):
    assert r.status_code == 422, r.text
    body = r.json()
    return {e["field"]: e["msg"] for e in body["detail"]}, body["message"]


def test_post_custom_points_equals_the_in_process_render(stack):
    _, web = stack
    r = _render(web, "POST", volume="mri_head", rx=90, tf=POINTS, classification="post", size=128)
    assert r.status_code == 200, r.text
    head = load_volume("mri_head")
    res = render(head, RenderParams(rx=90, tf=custom(POINTS), classification="post"))
    assert r.content == encode(res.image, "png", 128, grey=res.grey)
    grey = _render(web, "POST", volume="mri_head", rx=90, classification="post", size=128)
    assert grey.status_code == 200 and grey.content != r.content


@pytest.mark.parametrize("points, row, text", [
    ([[0, 0, 0, 0, 0], [0, 1, 1, 1, 1]], 1, "strictly increasing"),
    ([[0, 0, 0, 0, 0], [10, 1, 1, 1, 1.5]], 1, "must lie in [0, 1]"),
    ([[0, 0, 0, 0, 0], [10, 1, 1, 1]], 1, "must be (value, r, g, b, a)"),
    ([[0, 0, 0, 0, 0], [5, 0, 0, 0, 0], [3, 1, 1, 1, 1]], 2, "strictly increasing"),
    ([], None, "1 to 256 control points"),
])
def test_bad_points_are_422_naming_the_row(stack, points, row, text):
    _, web = stack
    errs, message = _field_errors(_render(web, "POST", volume="mri_head", tf=points))
    assert text in errs["tf"] and "tf" in message
    if row is not None:
        assert f"control point {row}" in errs["tf"]


def test_get_refuses_points_and_says_post_takes_them(stack):
    _, web = stack
    errs, _ = _field_errors(_render(web, "GET", volume="mri_head", tf="[[0,0,0,0,0],[255,1,1,1,1]]"))
    assert "only in the JSON body of POST" in errs["tf"] and "grey" in errs["tf"]


def test_window_level_api_equals_cli_and_the_ramp(stack, tmp_path):
    _, web = stack
    q = {"volume": "mri_head", "rx": 90, "window_center": 110, "window_width": 90, "size": 128}
    get, post = _render(web, "GET", **q), _render(web, "POST", **q)
    assert get.status_code == post.status_code == 200 and get.content == post.content
    head = load_volume("mri_head")
    st = head.stats
    res = render(head, RenderParams(rx=90, tf=window_ramp(110, 90, WINDOW_AMAX, st["vmin"], st["vmax"])))
    assert get.content == encode(res.image, "png", 128, grey=res.grey)
    out = tmp_path / "w.png"
    subprocess.run([sys.executable, "-m", "web.cli", "render", "--volume", "mri_head", "--rx", "90", "--window-center", "110",
                    "--window-width", "90", "--size", "128", "-o", str(out)], check=True, capture_output=True, timeout=600)
    assert out.read_bytes() == get.content
    other = _render(web, "GET", **{**q, "window_center": 60})
    assert other.status_code == 200 and other.content != get.content


@pytest.mark.parametrize("method", ["GET", "POST"])
def test_window_misuse_is_422_naming_the_field(stack, method):
    _, web = stack
    errs, _ = _field_errors(_render(web, method, volume="mri_head", window_center=40))
    assert "window_width" in errs and "both" in errs["window_width"]
    errs, _ = _field_errors(_render(web, method, volume="mri_head", window_width=40))
    assert "window_center" in errs
    errs, _ = _field_errors(_render(web, method, volume="mri_head", window_center=40, window_width=0))
    assert "window_width" in errs
    errs, _ = _field_errors(_render(web, method, volume="mri_head", window_center="abc", window_width=10))
    assert "window_center" in errs
    errs, _ = _field_errors(_render(web, method, volume="mri_head", tf="grey", window_center=40, window_width=80))
    assert "tf" in errs and "either" in errs["tf"]


def test_form_has_the_window_inputs(stack):
    _, web = stack
    page = httpx.get(web.url + "/", timeout=30).text
    for name in ("window_center", "window_width"):
        assert f'name="{name}"' in page and 'placeholder="off"' in page


def test_cli_window_needs_both_flags(tmp_path):
    r = subprocess.run([sys.executable, "-m", "web.cli", "render", "--window-center", "40", "-o", str(tmp_path / "x.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--window-width" in r.stderr and not (tmp_path / "x.png").exists()
