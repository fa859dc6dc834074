"""Shared fixtures: small phantoms and the special angles of the hard-case tests."""

from __future__ import annotations

import importlib
import os

import numpy as np
import pytest

#: The angles the core issue lists as hard cases (degrees).
SPECIAL_ANGLES = (
    0.0, -0.0, 1e-12, 45.0, -45.0, 89.999999, -89.999999, 90.0, -90.0, 90.000001, -90.000001,
    135.0, -135.0, 179.999999, -179.999999, 180.0, -180.0, 180.0 + 1e-9, 180.0 - 1e-9, 270.0, 360.0, 1e6,
)

#: Shapes [z, y, x]: cubic, odd, even, non-cubic and degenerate.
SHAPES = ((16, 16, 16), (15, 15, 15), (17, 32, 5), (1, 64, 64), (1, 1, 1), (12, 7, 20))


def angle_triples():
    """Each special angle about each axis alone, and mixed with others."""
    out = []
    for i, a in enumerate(SPECIAL_ANGLES):
        out += [(a, 0.0, 0.0), (0.0, a, 0.0), (0.0, 0.0, a), (a, a, a)]
        b = SPECIAL_ANGLES[(i + 7) % len(SPECIAL_ANGLES)]
        c = SPECIAL_ANGLES[(i + 13) % len(SPECIAL_ANGLES)]
        out.append((a, b, c))
    return out


@pytest.fixture(scope="session")
def phantom_path(tmp_path_factory):
    """A 32^3 float sphere saved as ball32.npy (the render-server and web tests' second volume)."""
    from renderer.phantoms import sphere

    p = tmp_path_factory.mktemp("vol") / "ball32.npy"
    np.save(p, sphere(32)[0])
    return str(p)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20261214)


# ---- command-line options -------------------------------------------------------------


def pytest_addoption(parser):
    parser.addoption(
        "--regenerate-golden", action="store_true", default=False,
        help="rewrite tests/golden/*.png from the current renderer instead of comparing against them "
             "(tests/renderer/test_golden.py); review the new images and commit them as a change of look",
    )


@pytest.fixture(scope="session")
def regenerate_golden(request) -> bool:
    return bool(request.config.getoption("--regenerate-golden"))


# ---- optional dependencies: skip locally, fail in CI ----------------------------------


def in_ci() -> bool:
    """True under CI (``CI=true``, as GitHub Actions, GitLab and most CI systems set it)."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require(available: bool, what: str, how: str) -> None:
    """The one rule for optional test dependencies (a browser, Dask, ...).

    If ``available`` is false: under ``CI=true`` the test FAILS (a CI run without the
    dependency must not stay green); elsewhere it is skipped with a reason that says what is
    missing and how to install it (``how``).
    """
    if available:
        return
    msg = f"{what} is not available; install it with: {how}"
    if in_ci():
        pytest.fail(f"{msg} (CI=true: a missing test dependency fails the run instead of skipping)", pytrace=False)
    pytest.skip(msg)


def importable(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True
