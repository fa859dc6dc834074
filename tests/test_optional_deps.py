"""The one rule for optional test dependencies (tests.conftest.require), run in a child
pytest: a missing browser or Dask fails under CI=true and is skipped, with the install
command, elsewhere.  The browser and Dask tests request their dependency through it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PROBE = '''
from tests.conftest import require

def test_needs_something_missing():
    require(False, "the frobnicator", "apt-get install frobnicator")

def test_needs_something_present():
    require(True, "python", "nothing")
'''


@pytest.mark.parametrize("ci", ["true", None])
def test_missing_dependency_fails_in_ci_and_skips_elsewhere(tmp_path, ci):
    probe = ROOT / "tests" / f"_probe_require_{os.getpid()}_{ci}.py"
    probe.write_text(PROBE)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci:
        env["CI"] = ci
    try:
        out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rfs", "-p", "no:cacheprovider", str(probe)],
                             cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    finally:
        probe.unlink()
    text = out.stdout + out.stderr
    if ci:
        assert out.returncode == 1, text
        assert "1 failed, 1 passed" in text and "the frobnicator is not available" in text and "CI=true" in text
    else:
        assert out.returncode == 0, text
        assert "1 passed, 1 skipped" in text
        assert "the frobnicator is not available; install it with: apt-get install frobnicator" in text


def test_browser_and_dask_tests_use_the_rule():
    for f in ("tests/web/test_browser.py", "tests/server/test_distributed.py", "tests/web/test_stream.py"):
        src = (ROOT / f).read_text()
        assert "require(" in src and "skipif" not in src and "importorskip" not in src, f


def test_no_test_skips_a_missing_dependency_on_its_own():
    """pytest.importorskip skips under CI=true too: every optional import goes through require."""
    bad = [str(f.relative_to(ROOT)) for f in (ROOT / "tests").rglob("*.py")
           if f.name != "test_optional_deps.py" and "importorskip(" in f.read_text()]
    assert not bad, bad
