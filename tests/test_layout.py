"""House rules that code can check: import direction, the two commands, CI entry point."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "renderer": r"(server|web|fastapi|uvicorn|starlette|socket|socketserver|asyncio|scipy|nibabel|pydicom|nrrd)",
    "server": r"(web|fastapi|uvicorn|starlette)",
}


def test_imports_go_one_way_web_server_renderer():
    bad = []
    for pkg, pattern in FORBIDDEN.items():
        for f in (ROOT / pkg).rglob("*.py"):
            for n, line in enumerate(f.read_text().splitlines(), 1):
                if re.match(rf"\s*(from|import)\s+{pattern}(\.|\s|$)", line):
                    bad.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_readme_starts_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert [ln.split()[0:2] for ln in block] == [["make", "run"], ["make", "test"]]
    assert "http://127.0.0.1:8000" in block[0]


def test_ci_runs_the_same_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^\s*(exec\s+)?make test\s*$", ci, re.M)


def test_every_package_is_installed():
    """A regular (non-editable) install ships every package directory (server/readers and
    web/api were once missing from a hand-written list)."""
    import tomllib

    from setuptools import find_packages

    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    found = set(find_packages(str(ROOT), include=conf["include"]))
    on_disk = {str(p.parent.relative_to(ROOT)).replace("/", ".") for top in ("renderer", "server", "web")
               for p in (ROOT / top).rglob("__init__.py")}
    assert on_disk <= found
