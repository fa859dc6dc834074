"""Shared fixtures: small phantoms and the special angles of the hard-case tests."""

from __future__ import annotations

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
