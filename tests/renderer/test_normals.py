"""Quantised gradients (renderer/normals.py): codes against exact directions, kernels against
their numpy twins, and the rendered error against the exact-normals path.

Tolerances, stated before measuring:
  * direction: rounding moves the point on the unfolded square by at most sqrt(2) / (Q - 1);
    on the octahedron that is at most sqrt(3) times longer (the fold is an isometry per
    triangle), and normalising divides by |w| >= 1 / sqrt(3), so a code is within
    3 sqrt(2) / (Q - 1) rad (0.96 degree) of its normal;
  * length: codes are 16 / 254 octaves apart, so a rebuilt length is within a factor
    2 ** (8 / 254) (3.3 %) of the true one inside the 16 kept octaves;
  * kernels vs twins: float32 storage, 1e-6 (the shading table) and equal codes;
  * image: the issue's rule for making quantised storage the default: its RMS error against
    the exact path must be below the zero-order-hold-vs-trilinear difference; we require a
    tenth of it, and every pixel within 16/255.
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer import normals
from renderer._kernels import normals as nk, normals_ref
from renderer.params import RenderParams
from renderer.pipeline import render
from renderer.shade import Lighting
from renderer.volume import Volume
from server.volumes import builtin_head


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_direction_codes_are_within_the_grid_bound(rng):
    g = _unit(rng, 20000) * rng.uniform(0.01, 100.0, (20000, 1))
    codes = np.empty(len(g), np.uint16)
    mags = np.empty(len(g), np.uint8)
    nk.encode(g[:, None, None, :].astype(np.float32).reshape(len(g), 1, 1, 3), -10.0,
              codes.reshape(-1, 1, 1), mags.reshape(-1, 1, 1))
    n = normals_ref.decode(codes)
    cos = np.clip((n * (-g / np.linalg.norm(g, axis=1, keepdims=True))).sum(1), -1, 1)
    worst = np.degrees(np.arccos(cos)).max()
    assert worst <= np.degrees(3 * np.sqrt(2) / (nk.Q - 1))
    # the six axis directions are on the grid exactly
    for axis in np.eye(3):
        for s in (1.0, -1.0):
            c = np.empty((1, 1, 1), np.uint16)
            nk.encode((s * axis).reshape(1, 1, 1, 3).astype(np.float32), -10.0, c, np.empty((1, 1, 1), np.uint8))
            assert np.allclose(normals_ref.decode(c.ravel())[0], -s * axis, atol=1e-12)


def test_length_codes_are_within_a_step(rng):
    lg_min = -6.0
    lengths = np.exp2(rng.uniform(lg_min + 0.01, lg_min + nk.MAG_OCTAVES - 0.01, 5000))
    g = (_unit(rng, 5000) * lengths[:, None]).astype(np.float32).reshape(-1, 1, 1, 3)
    codes, mags = np.empty((5000, 1, 1), np.uint16), np.empty((5000, 1, 1), np.uint8)
    nk.encode(g, lg_min, codes, mags)
    table = normals.Quantised(codes, mags, lg_min).length_table()
    rebuilt = table[mags.ravel()].astype(np.float64)
    true = np.linalg.norm(g.reshape(-1, 3).astype(np.float64), axis=1)
    assert np.abs(np.log2(rebuilt / true)).max() <= 8 / 254 + 1e-6


def test_flat_gradients_get_the_flat_codes():
    g = np.zeros((1, 1, 2, 3), np.float32)
    g[0, 0, 1] = (1e-11, 0, 0)
    c, m = np.empty((1, 1, 2), np.uint16), np.empty((1, 1, 2), np.uint8)
    nk.encode(g, -10.0, c, m)
    assert (c == nk.FLAT).all() and (m == 0).all()


@pytest.mark.nojit
def test_kernels_equal_numpy_twins(rng):
    g = rng.normal(size=(3, 4, 5, 3)).astype(np.float32)
    g[0, 0, 0] = 0.0
    a = np.empty((3, 4, 5), np.uint16), np.empty((3, 4, 5), np.uint8)
    b = np.empty((3, 4, 5), np.uint16), np.empty((3, 4, 5), np.uint8)
    nk.encode(g, -8.0, *a)
    normals_ref.encode(g, -8.0, *b)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    light = np.array([0.3, -0.4, -0.866])
    light /= np.linalg.norm(light)
    lt = Lighting(0.3, 0.6, 0.3, 20.0)
    ta = normals.shading_table(light, lt, "numba")
    tb = normals.shading_table(light, lt, "numpy")
    assert np.abs(ta - tb).max() <= 1e-6


def test_encode_region_equals_the_whole_volume_codes():
    vol = builtin_head()
    whole = normals.encode_region(vol, (0, 0, 0), vol.shape[::-1], "central")
    part = normals.encode_region(vol, (10, 20, 30), (70, 90, 60), "sobel")
    full_sobel = normals.encode_region(vol, (0, 0, 0), vol.shape[::-1], "sobel")
    assert np.array_equal(part.codes, full_sobel.codes[30:60, 20:90, 10:70])
    assert np.array_equal(part.mags, full_sobel.mags[30:60, 20:90, 10:70])
    assert whole.nbytes == 3 * vol.data.size  # the per-worker cache: 3 bytes per voxel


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
