"""The SIMD blends of ``renderer._kernels.lanes`` against the scalar blend, bit for bit.

The independent side is ``sampling._tri`` called channel by channel inside numba (the code
the lanes replaced), and the plain-Python fallbacks the module uses without the JIT.  Equal
means equal bits (``np.array_equal``), not a tolerance: the lanes promise the scalar order
of operations.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import config, njit

from renderer._kernels import lanes
from renderer._kernels.sampling import _tri, _tri_ch, _unpack

pytestmark = pytest.mark.skipif(config.DISABLE_JIT, reason="compares the JIT lanes with the scalar numba blend")


@njit
def _scalar_rows(tab, k, w):
    out = np.empty(4)
    for c in range(4):
        out[c] = _tri(np.float64(tab[k[0], c]), np.float64(tab[k[1], c]), np.float64(tab[k[2], c]),
                      np.float64(tab[k[3], c]), np.float64(tab[k[4], c]), np.float64(tab[k[5], c]),
                      np.float64(tab[k[6], c]), np.float64(tab[k[7], c]), w[0], w[1], w[2], w[3], w[4], w[5])
    return out


@njit
def _lane_rows(tab, vbase, v, w):
    r = lanes.blend_rows(tab, vbase, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], w[0], w[1], w[2], w[3], w[4], w[5])
    return np.array([r[0], r[1], r[2], r[3]])


@njit
def _lane_alpha(tab, vbase, v, w):
    return lanes.blend_alpha(tab, vbase, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], w[0], w[1], w[2], w[3], w[4],
                             w[5])


@njit
def _scalar_shaded(tab, k, f, s, w):
    out = np.empty(4)
    corner = np.empty((8, 4))
    for i in range(8):
        a = np.float64(tab[k[i], 3])
        for c in range(3):
            v = np.float64(tab[k[i], c]) * f[i] + a * s[i]
            corner[i, c] = v if v < a else a
        corner[i, 3] = a
    for c in range(4):
        out[c] = _tri(corner[0, c], corner[1, c], corner[2, c], corner[3, c], corner[4, c], corner[5, c],
                      corner[6, c], corner[7, c], w[0], w[1], w[2], w[3], w[4], w[5])
    return out


@njit
def _lane_shaded(tab, vbase, k, f, s, w):
    r = lanes.blend_shaded_rows(tab, vbase, k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7],
                                f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7],
                                s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], w[0], w[1], w[2], w[3], w[4], w[5])
    return np.array([r[0], r[1], r[2], r[3]])


@njit
def _scalar_voxels(data, z0, z1, y0, y1, x0, x1, w):
    out = np.empty(4)
    for c in range(4):
        out[c] = _tri(np.float64(data[z0, y0, x0, c]), np.float64(data[z0, y0, x1, c]),
                      np.float64(data[z0, y1, x0, c]), np.float64(data[z0, y1, x1, c]),
                      np.float64(data[z1, y0, x0, c]), np.float64(data[z1, y0, x1, c]),
                      np.float64(data[z1, y1, x0, c]), np.float64(data[z1, y1, x1, c]),
                      w[0], w[1], w[2], w[3], w[4], w[5])
    return out


@njit
def _lane_voxels(data, z0, z1, y0, y1, x0, x1, w):
    r = lanes.blend_voxels(data, z0, z1, y0, y1, x0, x1, w[0], w[1], w[2], w[3], w[4], w[5])
    return np.array([r[0], r[1], r[2], r[3]])


@njit
def _scalar_packed(data, gpack, gscale, z0, z1, y0, y1, x0, x1, w):
    """The scalar path the lanes replaced: the scalar blended, then each corner unpacked and
    the three gradient components blended one by one."""
    g = np.empty((8, 3))
    i = 0
    for z in (z0, z1):
        for y in (y0, y1):
            for x in (x0, x1):
                g[i, 0], g[i, 1], g[i, 2] = _unpack(gpack, gscale, z, y, x)
                i += 1
    out = np.empty(4)
    out[0] = _tri_ch(data, 0, z0, z1, y0, y1, x0, x1, w[0], w[1], w[2], w[3], w[4], w[5])
    for c in range(3):
        out[c + 1] = _tri(g[0, c], g[1, c], g[2, c], g[3, c], g[4, c], g[5, c], g[6, c], g[7, c],
                          w[0], w[1], w[2], w[3], w[4], w[5])
    return out


@njit
def _lane_packed(data, gpack, gscale, z0, z1, y0, y1, x0, x1, w):
    r = lanes.blend_packed(data, gpack, gscale, z0, z1, y0, y1, x0, x1, w[0], w[1], w[2], w[3], w[4], w[5])
    return np.array([r[0], r[1], r[2], r[3]])


def _weights(rng):
    fx, fy, fz = rng.random(3)
    return np.array([1.0 - fx, fx, (1.0 - fy) * (1.0 - fz), fy * (1.0 - fz), (1.0 - fy) * fz, fy * fz])


# (table dtype, stored value dtype, vbase): the table's row of value v is v - vbase
_TABLES = [(np.float64, np.uint8, 0), (np.float32, np.uint8, 0), (np.float64, np.int16, -20),
           (np.float64, np.uint16, 1000)]


@pytest.mark.parametrize("dtype, vdtype, vbase", _TABLES)
def test_blend_rows_is_the_scalar_blend_bit_for_bit(dtype, vdtype, vbase):
    rng = np.random.default_rng(1)
    tab = rng.random((256, 4)).astype(dtype)
    tab[:20] = 0.0  # empty rows, as a TF's transparent values
    for _ in range(2000):
        k = rng.integers(0, 256, 8)
        v = (k + vbase).astype(vdtype)  # the stored values whose rows are k
        w = _weights(rng)
        got = _lane_rows(tab, vbase, v, w)
        assert np.array_equal(got, _scalar_rows(tab, k.astype(np.uint64), w))
        assert np.array_equal(got, np.array(lanes._py_blend_rows(tab, vbase, *v, *w)))
        alpha = _lane_alpha(tab, vbase, v, w)
        assert alpha == got[3] and alpha == lanes._py_blend_alpha(tab, vbase, *v, *w)


def test_blend_shaded_rows_clamps_colour_to_alpha_and_keeps_alpha():
    rng = np.random.default_rng(2)
    a = rng.random(300)
    tab = np.concatenate([rng.random((300, 3)) * a[:, None], a[:, None]], axis=1)  # premultiplied
    for _ in range(2000):
        k = rng.integers(0, 300, 8).astype(np.uint64)
        f = rng.random(8) * 1.5  # ambient + diffuse up to 1.5: some corners clamp at alpha
        s = rng.random(8) * 0.5
        w = _weights(rng)
        vbase = int(rng.integers(-5, 5))
        v = (k.astype(np.int64) + vbase).astype(np.int16)
        got = _lane_shaded(tab, vbase, v, f, s, w)
        assert np.array_equal(got, _scalar_shaded(tab, k, f, s, w))
        assert np.array_equal(got, np.array(lanes._py_blend_shaded_rows(tab, vbase, *v, *f, *s, *w)))
    # alpha is the plain blend of the corners' alphas, whatever the shading
    k = np.arange(8, dtype=np.uint64)
    w = _weights(rng)
    assert _lane_shaded(tab, 0, k, np.full(8, 9.0), np.full(8, 9.0), w)[3] == _scalar_rows(tab, k, w)[3]


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint8, np.int16])
def test_blend_voxels_is_the_scalar_blend_bit_for_bit(dtype):
    rng = np.random.default_rng(3)
    if np.dtype(dtype).kind == "f":
        data = rng.random((5, 6, 7, 4)).astype(dtype)
    else:
        info = np.iinfo(dtype)
        data = rng.integers(info.min, info.max, (5, 6, 7, 4), endpoint=True).astype(dtype)
    for _ in range(1000):
        z0, y0, x0 = rng.integers(0, 4), rng.integers(0, 5), rng.integers(0, 6)
        z1, y1, x1 = z0 + rng.integers(0, 2), y0 + rng.integers(0, 2), x0 + rng.integers(0, 2)  # clamped: i1 == i0
        idx = tuple(np.uint64(i) for i in (z0, z1, y0, y1, x0, x1))
        w = _weights(rng)
        got = _lane_voxels(data, *idx, w)
        assert np.array_equal(got, _scalar_voxels(data, *idx, w))
        assert np.array_equal(got, np.array(lanes._py_blend_voxels(data, *idx, *w)))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_blend_packed_is_the_scalar_blend_bit_for_bit(dtype):
    """Scalar and packed gradient in one set of lanes, against the scalar blends of each;
    any word (every exponent, every 9-bit mantissa), and a brick's strided view of the data."""
    rng = np.random.default_rng(6)
    wide = (rng.random((6, 7, 9, 2)) * 250).astype(dtype)
    gpack = rng.integers(0, 2**32, (6, 7, 8), dtype=np.uint64).astype(np.uint32)
    gscale = np.ldexp(1.0, np.arange(32) - 20)
    for data in (np.ascontiguousarray(wide[:, :, :8, :1]), wide[:, :, 1:, 1:]):
        for _ in range(500):
            z0, y0, x0 = rng.integers(0, 5), rng.integers(0, 6), rng.integers(0, 7)
            z1, y1, x1 = z0 + rng.integers(0, 2), y0 + rng.integers(0, 2), x0 + rng.integers(0, 2)
            idx = tuple(np.uint64(i) for i in (z0, z1, y0, y1, x0, x1))
            w = _weights(rng)
            got = _lane_packed(data, gpack, gscale, *idx, w)
            assert np.array_equal(got, _scalar_packed(data, gpack, gscale, *idx, w))
            assert np.array_equal(got, np.array(lanes._py_blend_packed(data, gpack, gscale, *idx, *w)))


@pytest.mark.parametrize("dtype", [np.float32, np.uint8])
def test_blend_voxels_reads_strided_views(dtype):
    """A brick is a view: numba's layout "A", with channels maybe not adjacent."""
    rng = np.random.default_rng(5)
    wide = (rng.random((6, 6, 9, 8)) * 200).astype(dtype)
    for view in (wide[1:, :, 2:, :4], wide[:, :, :, ::2]):  # a sub-box; every second channel
        for _ in range(300):
            z0, y0, x0 = rng.integers(0, view.shape[0] - 1), rng.integers(0, 5), rng.integers(0, 6)
            idx = tuple(np.uint64(i) for i in (z0, z0 + 1, y0, y0 + 1, x0, x0 + 1))
            w = _weights(rng)
            assert np.array_equal(_lane_voxels(view, *idx, w), _scalar_voxels(view, *idx, w))


def test_nan_rows_propagate_like_the_scalar_blend():
    tab = np.zeros((8, 4))
    tab[3, 1] = np.nan
    k = np.arange(8, dtype=np.uint64)
    w = _weights(np.random.default_rng(4))
    got, want = _lane_rows(tab, 0, k, w), _scalar_rows(tab, k, w)
    assert np.isnan(got[1]) and np.isnan(want[1])
    assert np.array_equal(np.delete(got, 1), np.delete(want, 1))
