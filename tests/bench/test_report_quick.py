"""Smoke test of the report (bench/report/) on tiny inputs: every section is written and
every plot is a decodable PNG.  No timing is asserted: the numbers are whatever this
machine measured."""

from __future__ import annotations

import re

import pytest
from PIL import Image

from bench import report
from bench.report import knobs, scaling

SECTIONS = (
    "## 1. Fig. 2 measured",
    "## 2. Table 2 measured",
    "## 3. Accuracy knobs",
    "## 4. Scaling",
    "## 5. Stability",
)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    path = report.run(report.tiny(), out, log=lambda *a, **k: None)
    return out, path.read_text()


def test_every_section_is_written(generated):
    _, md = generated
    assert md.startswith("# PermWeb: accuracy and performance report")
    assert "* machine: " in md and "cores" in md
    positions = [md.find(s) for s in SECTIONS]
    assert all(p >= 0 for p in positions), [s for s, p in zip(SECTIONS, positions) if p < 0]
    assert positions == sorted(positions)
    cells = [c.strip() for line in md.splitlines() if line.startswith("|") for c in line.split("|")]
    assert "nan" not in [c.lower() for c in cells] and "inf" not in [c.lower() for c in cells]


def test_every_plot_exists_and_decodes(generated):
    out, md = generated
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md)
    assert len(linked) >= 8
    for name in linked:
        p = out / name
        assert p.is_file(), name
        with Image.open(p) as im:
            im.verify()
        with Image.open(p) as im:
            im.load()
            assert im.format == "PNG" and im.size[0] > 100 and im.size[1] > 100


def test_tables_have_the_expected_rows(generated):
    _, md = generated
    for th in ("| pre | 0 |", "| pre | 50 |", "| post | 10 |"):  # Table 2: every threshold, both orders
        assert th in md
    assert "| reference |" in md and "| ert | 0.9 |" in md and "| sampling | 0.5 |" in md
    assert "| 1 workers |" in md and "| 2 workers |" in md
    assert "duplicates" in md and "| yes |" in md  # continuity rows were evaluated


def test_pareto_front():
    pts = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 0.0), (1.5, 5.0)]
    assert knobs.frontier(pts) == [0, 1, 3]


def test_cost_model_fit_is_exact_on_a_cubic():
    sizes = [16, 32, 64]
    a, b, res = scaling.fit_cost(sizes, [2.0 + 3e-5 * n**3 for n in sizes])
    assert abs(a - 2.0) < 1e-9 and abs(b - 3e-5) < 1e-15 and abs(res).max() < 1e-9
