"""Reference-vs-fast: every numba kernel against its plain-numpy twin (renderer/_kernels).

Tolerance: both compute in float64 and store float32, with the same operation order per
sample, so results agree to float32 rounding: max abs difference <= 1e-6 on values in [0, 1].
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer._kernels import pps, pps_ref, raycast, variants
from renderer.params import MODE_CODES, RenderParams
from renderer.phantoms import shepp_logan, sphere
from renderer.pipeline import render
from renderer.transfer import preset
from renderer.view import View, make_geometry, permute
from renderer.volume import Volume
from renderer.warp import warp_composite
from tests.renderer.test_view import grid_points

TOL = 1e-6
ANGLES = [(0, 0, 0), (30, -20, 75), (90, 0, 0), (100, -135, 170), (0, 89.999999, 0), (179.999999, 0, 45)]


@pytest.fixture(scope="module")
def head_like():
    return Volume(shepp_logan(20), name="sl20")


SCENES = [("composite", c, s) for c in ("pre", "post") for s in (False, True)] + [
    (m, "pre", False) for m in ("mip", "minip", "average")
]


@pytest.mark.parametrize("angles", ANGLES)
@pytest.mark.parametrize("mode,classification,shading", SCENES)
@pytest.mark.parametrize("filt", ["zoh", "trilinear"])
def test_render_numba_equals_numpy(head_like, angles, mode, classification, shading, filt):
    # ert 1: every voxel is sampled, so the counts can be compared too
    p = RenderParams(*angles, mode=mode, filter=filt, classification=classification, shading=shading, tf="mri_head",
                     ert=1.0)
    a = render(head_like, p.with_(octree="off"), backend="numba")
    b = render(head_like, p, backend="numpy")  # the numpy twin never skips
    assert a.samples == b.samples == head_like.data.size
    assert np.abs(a.image - b.image).max() <= TOL
    if mode == "composite":  # and the octree at threshold 0 changes nothing (see renderer/octree.py)
        c = render(head_like, p.with_(octree="on"), backend="numba")
        assert c.info["octree_used"]
        assert np.abs(c.image - b.image).max() <= TOL


@pytest.mark.parametrize("angles", ANGLES[:3])
@pytest.mark.parametrize("classification", ["pre", "post"])
def test_early_termination_numba_equals_numpy(head_like, angles, classification):
    """The default early ray termination (0.99) stops both twins at the same sample."""
    p = RenderParams(*angles, classification=classification, shading=True, tf="mri_head")
    assert p.ert == 0.99
    a = render(head_like, p.with_(octree="off"), backend="numba")
    b = render(head_like, p, backend="numpy")  # the numpy twin never skips
    assert a.samples == b.samples <= head_like.data.size
    assert np.abs(a.image - b.image).max() <= TOL
    assert np.abs(render(head_like, p).image - b.image).max() <= TOL  # with the leaps


@pytest.mark.nojit
@pytest.mark.parametrize("angles", [(0, 0, 0), (33, -71, 128), (90, 180, 270)])
def test_small_render_numba_equals_numpy(angles):
    """Small enough to run under NUMBA_DISABLE_JIT=1 as well (make test runs both)."""
    vol = Volume(sphere(7)[0])
    for mode in ("composite", "mip"):
        p = RenderParams(*angles, mode=mode, shading=True, classification="post", ert=1.0)
        a, b = render(vol, p.with_(octree="off")), render(vol, p, backend="numpy")
        assert a.samples == vol.data.size
        assert np.abs(a.image - b.image).max() <= TOL


@pytest.mark.parametrize("angles", ANGLES + [(1e6, -0.0, 1e-12), (45, 45, 45)])
@pytest.mark.parametrize("shape", [(9, 14, 11), (1, 12, 12), (17, 32, 5)])
def test_kernel_owns_exactly_the_permuted_voxels(angles, shape):
    """Pull-form ownership (kernel) == push-form permutation (numpy), row by row."""
    g = make_geometry(shape, View(*angles))
    data = np.ones(shape + (1,), np.float32)
    sub = warp_composite(data, g, MODE_CODES["average"], 1, window=(0, 0, g.image_shape[0], g.image_shape[1]))
    s = permute(g, grid_points(shape))
    expect = np.zeros(g.image_shape, np.int64)
    np.add.at(expect, (s[:, 1], s[:, 0]), 1)
    assert sub.owned == data.size
    assert np.array_equal(sub.acc[..., 1].astype(np.int64), expect)


@pytest.mark.parametrize("mode", [raycast.MODE_OVER_PRE, raycast.MODE_OVER_POST, *MODE_CODES.values()])
def test_each_mode_runs_on_its_kernel_and_the_other_kernel_refuses_it(mode, monkeypatch):
    """The projections (MIP, MinIP, average) run on ``warp_project``, the over modes on
    ``warp_composite``: one source compiled with other constants, each without the other's
    code, so the wrong one must raise rather than leave the image blank."""
    projection = mode in MODE_CODES.values()
    assert variants.kernel_for(mode, 4) is (variants.warp_project if projection else raycast.warp_composite)
    g = make_geometry((6, 7, 8), View(30, -20, 75))
    data = np.full((6, 7, 8, 4 if mode == raycast.MODE_OVER_PRE else 1), 0.1, np.float32)
    window = (0, 0, g.image_shape[0], g.image_shape[1])
    assert warp_composite(data, g, mode, 1, window=window, ert=1.0).owned == data[..., 0].size
    other = raycast.warp_composite if projection else variants.warp_project
    monkeypatch.setattr(variants, "kernel_for", lambda *a: other)
    with pytest.raises(ValueError, match="kernel_for"):
        warp_composite(data, g, mode, 1, window=window, ert=1.0)


@pytest.mark.parametrize("bad", ["vtab", "lut", "codes", "packed", "scales"])
def test_the_kernel_refuses_tables_it_would_read_out_of_bounds(bad, monkeypatch):
    """The kernel reads its tables and per-voxel arrays without bounds checks, so a table of
    the wrong width, a normals array of another shape or too few exponent weights raise."""
    from renderer import normals

    g = make_geometry((6, 7, 8), View(30, -20, 75))
    data = np.full((6, 7, 8, 1), 3, np.uint8)
    window = (0, 0, g.image_shape[0], g.image_shape[1])
    vtab = np.full((8, 4), 0.1)
    lut = np.full((4, 4), 0.1, np.float32)
    kw = dict(window=window, ert=1.0, vtab=vtab, lut=lut, lut_scale=0.5)
    if bad == "vtab":
        kw["vtab"] = vtab[:, :3].copy()
    elif bad == "lut":
        kw.update(lut=lut[:, :3].copy(), vtab=None)
    elif bad == "codes":
        codes = normals.Quantised(np.zeros((6, 7, 7), np.uint16))
        kw.update(shading=True, quant=codes, stab=np.ones((65536, 2), np.float32))
    else:
        words = np.zeros((6, 7, 8 if bad == "scales" else 9), np.uint32)
        if bad == "scales":
            monkeypatch.setattr(normals.Packed, "scales", lambda self: np.ones(31))
        kw.update(shading=True, vtab=None, quant=normals.Packed(words, -10))
    mode = raycast.MODE_OVER_PRE if kw.get("vtab") is not None else raycast.MODE_OVER_POST
    why = {"vtab": "columns", "lut": "columns", "codes": "normals must", "packed": "gpack must", "scales": "exponents"}
    with pytest.raises(ValueError, match=why[bad]):
        warp_composite(data, g, mode, 1, **kw)


def test_pps_kernels_equal_numpy(rng):
    vol = rng.uniform(0, 200, (6, 7, 8)).astype(np.float32)
    tf = preset("mri_head", 0.0, 200.0, {"p50": 20, "p75": 50, "p90": 90, "p98": 150, "p99": 180})
    lut, lo, sc = tf.table(0.0, 200.0)
    a = np.empty(vol.shape + (4,), np.float32)
    b = np.empty_like(a)
    pps.classify(vol, lut, lo, sc, a)
    pps_ref.classify(vol, lut, lo, sc, b)
    assert np.abs(a - b).max() <= TOL
    grad = rng.normal(size=vol.shape + (3,)).astype(np.float32)
    grad[0, 0, 0] = 0.0
    light = np.array([0.3, -0.4, -0.866])
    pps.shade(a, grad, light, 0.3, 0.6, 0.3, 20.0, b)
    c = np.empty_like(a)
    pps_ref.shade(a, grad, light, 0.3, 0.6, 0.3, 20.0, c)
    assert np.abs(b - c).max() <= TOL
    assert (b[..., :3] <= b[..., 3:4] + 1e-7).all()  # associated colours never exceed alpha


@pytest.mark.nojit
@pytest.mark.parametrize("p", [1.0, 2.0, 7.0, 20.0, 128.0, 256.0, 1.5, 20.25, 255.9])
def test_power_equals_pow(p):
    """The specular power by squaring (whole exponents) or pow() (else) against numpy's pow:
    relative error <= 1e-12 (a few float64 roundings per squaring step, far below 1e-6)."""
    from renderer._kernels.shading import power

    x = np.concatenate([np.linspace(0.0, 1.0, 257), [1e-3, 0.999999, 0.5**0.5]])
    got = np.array([power(float(v), p) for v in x])
    want = x**p
    assert np.allclose(got, want, rtol=1e-12, atol=1e-300)


@pytest.mark.nojit
@pytest.mark.parametrize("p", [1.0, 2.0, 7.0, 20.0, 21.0, 255.0, 256.0, 1.5, 20.25])
def test_power_of_square_equals_pow(p):
    """The highlight from |N.L|^2 (``power_of_square``, as shade_factor computes it) against
    numpy's pow of |N.L| itself: relative error <= 1e-12 (the square's rounding, raised to at
    most the 128th power, is about 1.4e-14)."""
    from renderer._kernels.shading import power_of_square

    c = np.concatenate([np.linspace(0.0, 1.0, 257), [1e-3, 0.999999, 0.5**0.5]])
    got = np.array([power_of_square(float(v) * float(v), float(v), p) for v in c])
    assert np.allclose(got, c**p, rtol=1e-12, atol=1e-300)


class _FakeCache:
    def __init__(self, path):
        self._cache_path = str(path)
        self.flushed = 0

    def flush(self):
        self.flushed += 1


def test_a_cached_kernel_is_flushed_when_any_kernel_source_changes(tmp_path, monkeypatch):
    """numba keys its cache to the defining file only; renderer._kernels.follow_sources
    flushes a kernel's cache when any module of the package (inlined device functions)
    changed, and only then."""
    import renderer._kernels as kpkg

    src = tmp_path / "src"
    src.mkdir()
    (src / "raycast.py").write_text("kernel")
    (src / "sampling.py").write_text("device functions v1")
    digest = kpkg.sources_digest(src)
    monkeypatch.setattr(kpkg, "_package_digest", lambda: digest)  # the package's sources -> src
    k = type("K", (), {"__name__": "warp", "_cache": _FakeCache(tmp_path / "cache")})()
    kpkg.follow_sources(k)
    assert k._cache.flushed == 1 and (tmp_path / "cache" / "warp.sources").read_text() == digest  # no stamp yet
    kpkg.follow_sources(k)
    assert k._cache.flushed == 1  # same sources: the cache stays
    (src / "sampling.py").write_text("device functions v2")
    digest = kpkg.sources_digest(src)  # a sibling module changed: another digest ...
    assert digest != (tmp_path / "cache" / "warp.sources").read_text()
    kpkg.follow_sources(k)
    assert k._cache.flushed == 2  # ... so the kernel's cache is flushed
    kpkg.follow_sources(type("P", (), {"__name__": "plain"})())  # NUMBA_DISABLE_JIT: a plain function, no cache
