"""``sampling.sample``'s lazy order (transparency first) against its eager order, bit for bit.

The warp kernel asks for the lazy order after a transparent sample.  It must change nothing
the kernel uses: a visible sample is the same bits either way, and a transparent one is
still transparent (alpha <= 0 pre-classified, table opacity <= 0 post-classified), with the
same scalar.  The cases mix transparent and visible corners on purpose: integer volumes
whose table has many transparent values, and scalars around a post-classification table's
transparent stretch.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from renderer._kernels.sampling import FILTER_TRILINEAR, sample
from renderer._kernels.shading import lut_rgba


@njit
def _sample(data, p, ch, vtab, vbase, stab, normals, gpack, gscale, table_mode, shade, lut, lut_lo,
            lut_scale, lazy):
    r = sample(data, p[0], p[1], p[2], FILTER_TRILINEAR, ch, vtab, vbase, stab, normals, gpack, gscale,
               table_mode, shade, False, lut, lut_lo, lut_scale, lazy)
    return np.array([r[0], r[1], r[2], r[3]])


def _points(rng, shape, n):
    """Points inside the volume, on its faces and beyond them (clamp to edge)."""
    nz, ny, nx = shape
    pts = rng.uniform(-1.0, 1.0, (n, 3)) + rng.uniform(0, 1, (n, 3)) * np.array([nx, ny, nz], float)
    pts[: n // 10] = np.floor(pts[: n // 10])  # integer positions: some weights exactly 0
    return pts


def _codes(rng, shape, n_codes):
    """Random direction codes below ``n_codes`` and random packed gradients (any exponent
    and mantissas) with their weights per exponent."""
    normals = rng.integers(0, n_codes, shape).astype(np.uint16)
    gpack = rng.integers(0, 2**32, shape, dtype=np.uint64).astype(np.uint32)
    gscale = np.ldexp(1.0, np.arange(32) - 24)
    return normals, gpack, gscale


@pytest.mark.parametrize("seed", range(4))
def test_lazy_pre_shaded_matches_eager(seed):
    rng = np.random.default_rng(seed)
    shape = (9, 8, 7)
    data = rng.integers(0, 40, shape + (1,)).astype(np.uint8)
    vbase = 0
    alpha = np.where(rng.random(40) < 0.85, 0.0, rng.random(40)).astype(np.float32)
    vtab = np.column_stack([rng.random((40, 3)) * alpha[:, None], alpha]).astype(np.float32)
    stab = rng.random((64, 2)).astype(np.float32)
    normals, gpack, gscale = _codes(rng, shape, 64)
    lut = np.zeros((2, 4), np.float32)
    seen = [0, 0]
    for p in _points(rng, shape, 3000):
        args = (data, p, 1, vtab, vbase, stab, normals, gpack, gscale, 1, True, lut, 0.0, 1.0)
        eager, lazy = _sample(*args, False), _sample(*args, True)
        if eager[3] > 0.0:
            seen[1] += 1
            assert np.array_equal(lazy, eager), p
        else:
            seen[0] += 1
            assert lazy[3] <= 0.0 and np.all(eager[:3] == 0.0), p
    assert min(seen) > 300  # both kinds of sample were tested


@pytest.mark.parametrize("seed", range(4))
def test_lazy_post_gradient_matches_eager(seed):
    rng = np.random.default_rng(seed)
    shape = (9, 8, 7)
    data = rng.uniform(0.0, 100.0, shape + (1,))
    lut = rng.random((64, 4)).astype(np.float32)
    lut[10:40, 3] = 0.0  # values about 16..63 are transparent
    lut_lo, lut_scale = 0.0, 63 / 100.0
    normals, gpack, gscale = _codes(rng, shape, 64)
    vtab = np.zeros((0, 4), np.float32)
    stab = np.zeros((0, 2), np.float32)
    seen = [0, 0]
    for p in _points(rng, shape, 3000):
        args = (data, p, 1, vtab, 0, stab, normals, gpack, gscale, 2, False, lut, lut_lo, lut_scale)
        eager, lazy = _sample(*args, False), _sample(*args, True)
        assert lazy[0] == eager[0], p
        if lut_rgba(lut, lut_lo, lut_scale, eager[0])[3] > 0.0:
            seen[1] += 1
            assert np.array_equal(lazy, eager), p
        else:
            seen[0] += 1
    assert min(seen) > 300
