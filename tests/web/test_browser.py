"""The form in a real browser: Playwright driving Debian's chromium against the real stack.

Needs Debian's chromium (``make test`` installs it when run as root, as CI is) and the
playwright package (the ``browser`` extra).  Missing either: under ``CI=true`` every test here
fails, elsewhere it is skipped with the install command (tests.conftest.require).
"""

from __future__ import annotations

import io
import shutil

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
