"""Quantised gradients (renderer/normals.py): codes against exact directions, kernels against
their numpy twins, and the rendered error against the exact-normals path.

Tolerances, stated before measuring:
  * direction: rounding moves the point on the unfolded square by at most sqrt(2) / (Q - 1);
    on the octahedron that is at most sqrt(3) times longer (the fold is an isometry per
    triangle), and normalising divides by |w| >= 1 / sqrt(3), so a code is within
    3 sqrt(2) / (Q - 1) rad (0.96 degree) of its normal;
  * packed gradients: each component is rounded to a multiple of 2**k where the largest is
    at least 127.75 * 2**k (k held at the volume's lowest exponent k0 aside), so the error
    vector is at most sqrt(3) / 2 * 2**k long: within sqrt(3) / 255.5 (0.68 %) of the
    gradient's length, and (sqrt(3) / 2) 2**k0 absolutely below that range;
  * kernels vs twins: float32 storage, 1e-6 (the shading table) and equal codes and words;
  * image: the issue's rule for making quantised storage the default: its RMS error against
    the exact path must be below the zero-order-hold-vs-trilinear difference; we require a
    tenth of it, and every pixel within 16/255.
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer import normals
from renderer.gradient import gradient
from renderer._kernels import normals as nk, normals_ref
from renderer.params import RenderParams
from renderer.pipeline import render
from renderer.shade import Lighting
from renderer.volume import Volume
from server.volumes import builtin_head


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _encode(g):
    """Direction codes uint16 [n] of gradients [n, 3] (as float32, as the volume stores them)."""
    codes = np.empty(len(g), np.uint16)
    nk.encode(g.astype(np.float32).reshape(-1, 1, 1, 3), 0, codes.reshape(-1, 1, 1))
    return codes


def _pack(g, k0):
    """Packed words uint32 [n] of gradients [n, 3]."""
    words = np.empty(len(g), np.uint32)
    nk.encode(g.reshape(-1, 1, 1, 3), k0, words.reshape(-1, 1, 1))
    return words


def test_direction_codes_are_within_the_grid_bound(rng):
    g = _unit(rng, 20000) * rng.uniform(0.01, 100.0, (20000, 1))
    codes = _encode(g)
    n = normals_ref.decode(codes)
    cos = np.clip((n * (-g / np.linalg.norm(g, axis=1, keepdims=True))).sum(1), -1, 1)
    worst = np.degrees(np.arccos(cos)).max()
    assert worst <= np.degrees(3 * np.sqrt(2) / (nk.Q - 1))
    # the six axis directions are on the grid exactly
    for axis in np.eye(3):
        for s in (1.0, -1.0):
            c = _encode((s * axis).reshape(1, 3))
            assert np.allclose(normals_ref.decode(c.ravel())[0], -s * axis, atol=1e-12)


def test_packed_gradients_are_within_their_rounding(rng):
    k0 = -30
    scales = np.ldexp(1.0, k0 + np.arange(nk.PACK_EXPONENTS))
    # lengths over 20 octaves above the exact range, some just below a power of two (the
    # rounding up to 256 that moves to the next exponent), then some below the range
    lengths = np.exp2(rng.uniform(k0 + 8.5, k0 + 28.0, 20000))
    g = _unit(rng, 20000) * lengths[:, None]
    g[:200] = np.ldexp(255.7 / 256.0, rng.integers(k0 + 9, k0 + 25, 200))[:, None] * np.array([1.0, 0.3, -0.2])
    g = g.astype(np.float32).astype(np.float64)
    back = normals_ref.unpack(_pack(g, k0), scales)
    err = np.linalg.norm(back - g, axis=1)
    assert (err <= np.sqrt(3) / 255.5 * np.linalg.norm(g, axis=1)).all()
    cos = (back * g).sum(1) / (np.linalg.norm(back, axis=1) * np.linalg.norm(g, axis=1))
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= np.degrees(np.arcsin(np.sqrt(3) / 255.5))
    tiny = _unit(rng, 1000) * np.exp2(rng.uniform(k0 - 4, k0 + 7, (1000, 1)))
    assert (np.linalg.norm(normals_ref.unpack(_pack(tiny, k0), scales) - tiny, axis=1) <= np.sqrt(3) / 2 * 2.0**k0).all()
    # a central difference of integer data (a multiple of 1/2) is kept exactly
    half = rng.integers(-255, 256, (1000, 3)) * 0.5
    assert np.array_equal(normals_ref.unpack(_pack(half, -8), np.ldexp(1.0, -8 + np.arange(32))), half)


def test_flat_gradients_get_the_flat_codes():
    g = np.zeros((1, 1, 2, 3), np.float32)
    g[0, 0, 1] = (1e-11, 0, 0)
    c = np.empty((1, 1, 2), np.uint16)
    nk.encode(g, 0, c)
    assert (c == nk.FLAT).all()
    w = np.empty((1, 1, 2), np.uint32)
    nk.encode(g, -10, w)
    assert (w == nk.PACK_FLAT).all()
    assert (normals_ref.unpack(w, np.ldexp(1.0, -10 + np.arange(32))) == 0.0).all()


@pytest.mark.nojit
def test_kernels_equal_numpy_twins(rng):
    g = rng.normal(size=(3, 4, 5, 3)).astype(np.float32) * np.exp2(rng.uniform(-12, 8, (3, 4, 5, 1))).astype(np.float32)
    g[0, 0, 0] = 0.0
    g[0, 0, 1] = (255.75 / 64, 0.5, -0.25)  # rounds up to 256: the next exponent
    a, b = np.empty((3, 4, 5), np.uint16), np.empty((3, 4, 5), np.uint16)
    nk.encode(g, 0, a)
    normals_ref.encode(g, 0, b)
    assert np.array_equal(a, b)
    wa, wb = np.empty((3, 4, 5), np.uint32), np.empty((3, 4, 5), np.uint32)
    nk.encode(g, -20, wa)
    normals_ref.encode(g, -20, wb)
    assert np.array_equal(wa, wb)
    light = np.array([0.3, -0.4, -0.866])
    light /= np.linalg.norm(light)
    lt = Lighting(0.3, 0.6, 0.3, 20.0)
    ta = normals.shading_table(light, lt, "numba")
    tb = normals.shading_table(light, lt, "numpy")
    assert np.abs(ta - tb).max() <= 1e-6


@pytest.mark.parametrize("packed", [False, True])
def test_encode_region_equals_the_whole_volume_codes(packed):
    vol = builtin_head()
    whole = normals.encode_region(vol, (0, 0, 0), vol.shape[::-1], "central", packed=packed)
    part = normals.encode_region(vol, (10, 20, 30), (70, 90, 60), "sobel", packed=packed)
    full_sobel = normals.encode_region(vol, (0, 0, 0), vol.shape[::-1], "sobel", packed=packed)
    assert np.array_equal(part.codes, full_sobel.codes[30:60, 20:90, 10:70])
    assert whole.nbytes == (4 if packed else 2) * vol.data.size  # the per-worker cache per voxel


@pytest.mark.nojit
@pytest.mark.parametrize("packed", [False, True])
@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.float32, np.float64])
@pytest.mark.parametrize("shape", [(5, 7, 6), (1, 4, 9), (6, 1, 1)])
def test_fused_gradient_codes_equal_the_float32_gradient_array_path(rng, packed, dtype, shape):
    """The one-pass kernel (central differences per voxel, threaded) gives the same words as
    renderer.gradient's float32 array of the whole volume, encoded; for a region, and for
    axes of one voxel (one-sided differences of nothing)."""
    data = (rng.normal(size=shape) * 40).astype(dtype)
    vol = Volume(data, spacing=(1.25, 0.5, 0.8))
    out = np.empty(shape, np.uint32 if packed else np.uint16)
    normals_ref.encode(gradient(data, vol.spacing, "central"), normals.k0_for(vol), out)
    for backend in ("numba", "numpy"):
        got = normals.encode_region(vol, (0, 0, 0), shape[::-1], "central", backend, packed=packed)
        assert np.array_equal(got.codes, out), backend
    nz, ny, nx = shape
    box = ((nx // 3, ny // 2, nz // 2), (nx, ny, nz))
    part = normals.encode_region(vol, *box, "central", packed=packed)
    assert np.array_equal(part.codes, out[nz // 2:, ny // 2:, nx // 3:])


@pytest.fixture(scope="module")
def head():
    return builtin_head()


@pytest.mark.parametrize("classification", ["pre", "post"])
@pytest.mark.parametrize("angles", [(90, 0, 0), (20, -30, 10), (120, 40, -30)])
def test_quantised_image_error_is_far_below_zoh_vs_trilinear(head, classification, angles):
    p = RenderParams(*angles, tf="mri_head", shading=True, classification=classification)
    exact = render(head, p.with_(normals="exact")).image.astype(np.float64)
    quant = render(head, p.with_(normals="quantized"))
    zoh = render(head, p.with_(normals="exact", filter="zoh")).image.astype(np.float64)
    assert "quantised" in quant.stage("gradient").why
    rms = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)))  # noqa: E731
    assert rms(quant.image, exact) <= 0.1 * rms(zoh, exact)
    assert np.abs(quant.image - exact).max() <= 16 / 255


@pytest.mark.parametrize("angles", [(30, -20, 75), (90, 0, 0)])
def test_packed_post_shading_is_lossless_on_integer_data(angles, rng):
    """Central differences of integer data on a 1 mm grid are multiples of 1/2 below the
    value range: every one is a 9-bit mantissa times 2**-1 or finer, so the packed gradients
    hold them exactly and post-classified shading equals the exact path (within the twins'
    1e-6; the direction codes missed it by up to 3.4/255 on the CT)."""
    data = rng.integers(0, 256, (14, 16, 12)).astype(np.uint8)
    data[4:10, 5:12, 3:9] = 200
    p = RenderParams(*angles, tf="grey", shading=True, classification="post")
    quant = render(Volume(data), p)
    assert "packed" in quant.stage("gradient").why
    exact = render(Volume(data), p.with_(normals="exact"))
    assert np.abs(quant.image - exact.image).max() <= 1e-6


@pytest.mark.parametrize("classification", ["pre", "post"])
@pytest.mark.parametrize("filt", ["zoh", "trilinear"])
@pytest.mark.parametrize("tf,shading", [("mri_head", True), ("grey", True), ("grey", False)])
def test_quantised_numba_equals_numpy_on_integer_data(classification, filt, tf, shading, rng):
    """Integer scalars, classified (pre: per corner through the value table; a grey table
    takes the one-channel path) against the twin that blends every channel."""
    data = rng.integers(0, 200, (9, 12, 11)).astype(np.uint8)
    data[3:7, 4:9, 2:8] = 230
    p = RenderParams(30, -20, 75, tf=tf, shading=shading, classification=classification, filter=filt)
    a = render(Volume(data), p.with_(octree="off"))
    b = render(Volume(data), p, backend="numpy")
    c = render(Volume(data), p.with_(octree="on"))
    assert np.abs(a.image - b.image).max() <= 1e-6
    assert np.abs(c.image - b.image).max() <= 1e-6
