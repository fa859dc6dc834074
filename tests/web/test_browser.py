"""The form and the viewer in a real browser: Playwright driving Debian's chromium against
the real stack (the viewer: drag, refine, frame order, URL state, zoom, HTTP fallback and
busy, turntable GIF; a screenshot goes to $PERMWEB_TEST_ARTIFACTS or pytest's tmp, printed).

Needs Debian's chromium (``make test`` installs it when run as root, as CI is) and the
playwright package (the ``browser`` extra).  Missing either: under ``CI=true`` every test here
fails, elsewhere it is skipped with the install command (tests.conftest.require).
"""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.conftest import importable, require

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module", autouse=True)
def _browser_available():
    """Checked before the stack starts (autouse fixtures come first)."""
    require(importable("playwright.sync_api"), "the playwright package", ".venv/bin/pip install -e '.[browser]'")
    require(shutil.which("chromium") is not None, "Debian's chromium (/usr/bin/chromium)",
            "sudo apt-get install chromium (make test does it when run as root)")


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def test_form_renders_the_head_and_reports_stages(stack, browser, tmp_path):
    _, web = stack
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    page.goto(web.url + "/", wait_until="load")
    assert page.locator("#render-form").is_visible()
    # the dropdowns come from the renderer's registries
    modes = page.locator("select[name=mode] option").all_inner_texts()
    assert {"composite", "mip", "minip", "average"} <= {m.strip() for m in modes}
    page.select_option("select[name=mode]", "composite")
    page.fill("input[name=rx]", "90")
    page.click("#render-button")
    page.wait_for_function("document.getElementById('image').naturalWidth > 0", timeout=120_000)
    timing = page.locator("#timing").inner_text()
    assert "ms" in timing
    stages = page.locator("#stages").inner_text()
    assert "warp_composite" in stages
    shot = page.screenshot(path=str(tmp_path / "form.png"), full_page=True)
    shutil.copy(tmp_path / "form.png", "/tmp/permweb_form.png")  # for a human look
    img = Image.open(io.BytesIO(shot))
    assert img.size[0] >= 1000
    # the rendered picture itself is not blank
    src = page.evaluate("document.getElementById('image').src")
    data = page.evaluate(
        """async (u) => { const r = await fetch(u); const b = new Uint8Array(await r.arrayBuffer()); return Array.from(b); }""",
        src,
    )
    pic = np.asarray(Image.open(io.BytesIO(bytes(data))).convert("L"))
    assert pic.max() > 100
    page.close()


def test_bad_value_shows_the_validation_message(stack, browser):
    _, web = stack
    page = browser.new_page()
    page.goto(web.url + "/", wait_until="load")
    # bypass the browser's own min/max checks so the server's 422 is what the user sees
    page.evaluate("document.getElementById('render-form').noValidate = true")
    page.evaluate("document.querySelector('[name=size]').removeAttribute('max')")
    page.fill("[name=size]", "99999")
    page.click("#render-button")
    page.wait_for_function("!document.getElementById('error').hidden", timeout=60_000)
    assert "size" in page.locator("#error").inner_text()
    page.close()


# ---- the viewer (web/static/viewer.js): the picture is the control -------------------------

def _artefact_dir(tmp_path):
    d = os.environ.get("PERMWEB_TEST_ARTIFACTS")
    out = Path(d) if d else tmp_path
    out.mkdir(parents=True, exist_ok=True)
    return out


def _open_viewer(browser, web, query: str = "", init: str | None = None, calibrate: bool = False):
    """The page at ``query``, plus calibrate=false unless ``calibrate``: drafts keep the
    rule-based setting, no seconds-long background calibration of the head."""
    if not calibrate:
        query = (query + "&" if query else "?") + "calibrate=false"
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    if init:
        page.add_init_script(init)
    page.goto(web.url + "/" + query, wait_until="load")
    page.wait_for_function("window.permweb && window.permweb.frames.length > 0", timeout=120_000)
    return page, errors


def _picture(page) -> str:
    return page.evaluate("""() => { const i = document.getElementById('image'), c = document.createElement('canvas');
        c.width = i.naturalWidth; c.height = i.naturalHeight; c.getContext('2d').drawImage(i, 0, 0); return c.toDataURL(); }""")


def _full_frame_of_last_view(page):
    page.wait_for_function("""() => { const s = window.permweb, f = s.frames[s.frames.length - 1];
        return f && f.quality === 'full' && f.seq === s.seq; }""", timeout=120_000)


def test_viewer_loads_streams_and_a_drag_rotates_then_refines(stack, browser, tmp_path):
    _, web = stack
    page, errors = _open_viewer(browser, web)
    _full_frame_of_last_view(page)
    first = page.evaluate("window.permweb.frames[0]")
    assert first["transport"] == "websocket" and first["quality"] == "full"
    before, url_before = _picture(page), page.url
    box = page.locator("#frame").bounding_box()
    x0, y0 = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x0, y0)
    page.mouse.down()
    for i in range(1, 21):  # 40 px to the right, one move per frame time
        page.mouse.move(x0 + 2 * i, y0)
        page.wait_for_timeout(16)
    page.mouse.up()
    _full_frame_of_last_view(page)
    st = page.evaluate("window.permweb")
    # a drag to the right turns the front to the right: about screen y only, 0.5 deg per px
    ry = float(page.input_value("[name=ry]"))
    assert abs(ry + 20) < 0.01 and abs(float(page.input_value("[name=rx]"))) < 0.01
    assert "ry=-20" in page.url and page.url != url_before
    assert _picture(page) != before
    qualities = [f["quality"] for f in st["frames"]]
    assert "draft" in qualities and qualities[-1] == "full"
    assert st["arrived"] == sorted(set(st["arrived"])), "a frame arrived after a newer one"
    assert page.locator("#quality").inner_text().startswith("full")
    assert "warp_composite" in page.locator("#stages").inner_text() and "ms" in page.locator("#timing").inner_text()
    shot = _artefact_dir(tmp_path) / "viewer.png"
    page.screenshot(path=str(shot), full_page=True)
    print(f"viewer screenshot: {shot}")
    assert Image.open(shot).size[0] >= 1000
    # the URL holds the view: reloading it shows the same view
    page2, errors2 = _open_viewer(browser, web, "?" + page.url.split("?", 1)[1])
    assert float(page2.input_value("[name=ry]")) == ry
    page2.close()
    assert not errors and not errors2, errors + errors2
    page.close()


def test_viewer_wheel_zooms_and_double_click_resets(stack, browser):
    _, web = stack
    page, errors = _open_viewer(browser, web, "?rx=30")
    page.locator("#frame").hover()
    page.mouse.wheel(0, -300)
    _full_frame_of_last_view(page)
    assert float(page.input_value("[name=zoom]")) > 1.5 and "zoom=" in page.url
    page.locator("#frame").focus()
    page.keyboard.press("ArrowRight")
    assert abs(float(page.input_value("[name=ry]")) + 5) < 0.01
    page.locator("#frame").dblclick()
    _full_frame_of_last_view(page)
    assert float(page.input_value("[name=zoom]")) == 1 and float(page.input_value("[name=rx]")) == 0
    assert not errors, errors
    page.close()


def test_viewer_with_calibration_gets_calibrated_drafts_after_a_pause(stack, browser):
    """The page's default (calibrate on), on the 32^3 phantom: the full frame after the
    pause starts the scene's background calibration; later drafts of it come from the table."""
    _, web = stack
    page, errors = _open_viewer(browser, web, "?volume=ball32&size=64&shading=false", calibrate=True)
    _full_frame_of_last_view(page)
    box = page.locator("#frame").bounding_box()
    x0, y0 = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    drafts = []
    for _ in range(120):
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move(x0 + 6, y0)
        page.mouse.up()
        _full_frame_of_last_view(page)
        drafts = [f["setting"] for f in page.evaluate("window.permweb.frames") if f["quality"] == "draft"]
        if drafts and not drafts[-1].startswith("rule"):
            break
        page.wait_for_timeout(500)
    assert drafts and not drafts[-1].startswith("rule"), drafts[-5:]
    assert not errors, errors
    page.close()


def test_viewer_falls_back_to_http_and_says_busy_on_503(stack, browser):
    _, web = stack
    page, errors = _open_viewer(browser, web, init="window.WebSocket = undefined;")
    assert page.evaluate("window.permweb.frames[0].transport") == "http"
    page.route("**/api/v1/render", lambda route: route.fulfill(status=503, headers={"Retry-After": "1"},
                                                               body='{"detail": "busy"}'))
    page.fill("[name=rx]", "45")
    page.dispatch_event("[name=rx]", "change")
    page.wait_for_function("document.getElementById('timing').textContent.includes('busy, retrying')", timeout=30_000)
    page.unroute("**/api/v1/render")
    _full_frame_of_last_view(page)  # the retry after Retry-After gets the frame
    assert "rx=45" in page.url
    errors = [e for e in errors if "503" not in e]  # the browser logs the refused request itself
    assert not errors, errors
    page.close()


def test_turntable_downloads_a_gif_of_n_frames(stack, browser, tmp_path):
    _, web = stack
    page, errors = _open_viewer(browser, web, "?size=64")
    page.fill("#tt-frames", "6")
    page.click("#tt-button")
    page.wait_for_selector("#tt-download:not([hidden])", timeout=300_000)
    assert page.evaluate("document.getElementById('tt-progress').value") == 6
    with page.expect_download() as dl:
        page.click("#tt-download")
    path = _artefact_dir(tmp_path) / "turntable.gif"
    dl.value.save_as(str(path))
    gif = Image.open(path)
    assert gif.format == "GIF" and gif.n_frames == 6
    assert not errors, errors
    page.close()
