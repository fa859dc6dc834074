"""The viewer's constants come from Python, typed once: the page carries them as JSON
(web/pages.py viewer_config) and static/viewer.js and bench/bench_viewer.py do not repeat them."""

from __future__ import annotations

import json
import re
from pathlib import Path

from renderer.params import PARAM_RANGES
from web.pages import render_form
from web.stream import DRAFT_RULE, DRAFT_RULE_LABEL, REFINE_MS

ROOT = Path(__file__).resolve().parents[2]


def test_the_page_carries_the_registry_zoom_range_the_pause_and_the_draft_rule():
    page = render_form(["mri_head"])
    blob = re.search(r'<script id="viewer-config" type="application/json">(.*?)</script>', page, re.S).group(1)
    cfg = json.loads(blob)
    assert (cfg["zoom_min"], cfg["zoom_max"]) == PARAM_RANGES["zoom"][:2]
    assert cfg["refine_ms"] == REFINE_MS and cfg["draft_rule"] == DRAFT_RULE and cfg["draft_rule_label"] == DRAFT_RULE_LABEL


def test_viewer_js_and_the_bench_do_not_repeat_them():
    js = (ROOT / "web/static/viewer.js").read_text()
    for copy in (r"ZOOM_M(IN|AX)\s*=\s*[\d.]", r"REFINE_MS\s*=\s*\d", r"[\"']zoh[\"']", re.escape(DRAFT_RULE_LABEL)):
        assert not re.search(copy, js), copy
    bench = (ROOT / "bench/bench_viewer.py").read_text()
    assert not re.search(r"^REFINE_MS\s*=", bench, re.M) and "REFINE_MS" in bench


def test_the_turntable_frames_input_has_the_route_bound():
    from web.api.routes.turntable import MAX_FRAMES

    assert re.search(rf'id="tt-frames" min="2" max="{MAX_FRAMES}"', render_form(["mri_head"]))
