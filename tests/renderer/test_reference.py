"""render() (numba backend) against the independent push-form reference in tests/reference.py.

Tolerance, fixed before measuring: max abs difference <= 1e-5 on RGBA in [0, 1].  Both sides
compute in float64 and store float32 (the renderer's classified / gradient volumes and its
accumulator image are float32), so the expected difference is a few float32 ulps
(~1e-7); 1e-5 leaves room for the different operation order (map_coordinates vs the
kernel's lerps, R^T (s - c_s) + cv vs the affine form) but is far below anything a wrong
sample position, a wrong owner, a dropped voxel or a wrong compositing order would give
(a 0.5-degree change of view already moves the image by > 1e-2, see
test_tolerance_is_meaningful).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from renderer.gradient import gradient
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan, sphere
from renderer.pipeline import render
from renderer.transfer import TransferFunction
from renderer.view import View, make_geometry, permute
from renderer.volume import Volume
from tests import reference as ref

TOL = 1e-5

ANGLES = [
    (0, 0, 0),
    (90, 0, 0),
    (0, 90, 0),
    (0, 0, -90),
    (180, 0, 0),
    (90, 180, -90),
    (37, -61, 123),
    (-61, 123, 37),
    (170, -95, 135),
    (-150, 100, 200),
]


def _colour_tf(vmin: float, vmax: float) -> TransferFunction:
    """A coloured TF with partial opacities (so compositing order matters), placed by range."""
    span = vmax - vmin
    return TransferFunction(
        (
            (vmin, 0.0, 0.0, 0.0, 0.0),
            (vmin + 0.25 * span, 0.9, 0.3, 0.1, 0.05),
            (vmin + 0.6 * span, 0.2, 0.8, 0.3, 0.35),
            (vmax, 0.9, 0.9, 1.0, 0.8),
        ),
        name="test-colour",
    )


def _volumes():
    rng = np.random.default_rng(1234)
    rnd = ndimage.uniform_filter(rng.random((9, 20, 14)), 2)  # a little spatial coherence
    rnd = (rnd - rnd.min()) / (rnd.max() - rnd.min())
    return {
        "sphere24_f32": sphere(24)[0].astype(np.float32),
        "shepp24_f32": shepp_logan(24),
        "rand9x20x14_u8": np.rint(rnd * 255).astype(np.uint8),
        "rand9x20x14_f32": (rnd * 3.0 - 1.0).astype(np.float32),
    }


VOLS = _volumes()


@pytest.fixture(scope="module")
def vols():
    return {k: Volume(v, name=k) for k, v in VOLS.items()}


def _compare(vol: Volume, params: RenderParams):
    # the reference shades with the exact float gradient; the quantised normals (the
    # default) are held to the exact path in test_normals.py
    params = params.with_(normals="exact")
    fast = render(vol, params)
    slow = ref.render_reference(vol, params)
    assert fast.image.shape == slow.image.shape
    assert slow.owned == int(np.prod(slow.geom.nv))
    if params.ert == 1.0 and not fast.info.get("octree_used"):  # ERT and empty-space leaps skip samples
        assert fast.samples == slow.owned
    return float(np.abs(fast.image.astype(np.float64) - slow.image).max()), fast, slow


# ------------------------------------------------------------------------------------
# the reference's own building blocks
# ------------------------------------------------------------------------------------


@pytest.mark.parametrize("angles", ANGLES + [(12.5, -7.25, 300.0), (89.999999, 0, 0), (-179.999, 91, -91)])
def test_rotation_and_shears_match_the_geometry(angles):
    g = make_geometry((7, 9, 8), View(*angles))
    assert np.abs(ref.rotation(*angles) - g.R).max() <= 1e-15
    for k, deg in enumerate(angles):
        flip, a, b = ref.shear_factors(deg)
        assert bool(g.shear_table[k, 2]) == flip
        assert abs(g.shear_table[k, 3] - a) <= 1e-15 and abs(g.shear_table[k, 4] - b) <= 1e-15


@pytest.mark.parametrize("angles", ANGLES + [(12.5, -7.25, 300.0), (45, 45, 45)])
def test_paper_permutation_equals_renderer_permutation(angles):
    shape = (11, 16, 13)
    g = make_geometry(shape, View(*angles))
    z, y, x = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    q = np.stack([x, y, z], -1).reshape(-1, 3)
    mine = ref.perm(angles, q - g.o) + g.o_s
    assert np.array_equal(mine.astype(np.int64), permute(g, q))


def test_map_coordinates_is_clamp_to_edge_trilinear():
    rng = np.random.default_rng(5)
    d = rng.random((5, 6, 7, 1))
    p = rng.uniform(-3.0, 10.0, size=(500, 3))
    got = ref.trilinear(d, p)[:, 0]
    n = np.array([7, 6, 5])
    x = np.clip(p, 0, n - 1)
    i0 = np.minimum(np.floor(x).astype(int), n - 2)
    f = x - i0
    want = np.zeros(len(p))
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                w = (f[:, 0] if cx else 1 - f[:, 0]) * (f[:, 1] if cy else 1 - f[:, 1]) * (f[:, 2] if cz else 1 - f[:, 2])
                want += w * d[i0[:, 2] + cz, i0[:, 1] + cy, i0[:, 0] + cx, 0]
    assert np.abs(got - want).max() < 1e-12


def test_gradient_operators_match_scipy():
    rng = np.random.default_rng(7)
    f = rng.random((9, 11, 10)).astype(np.float32)
    sp = (1.0, 1.0, 1.0)
    sob = gradient(f, sp, "sobel")
    cen = gradient(f, sp, "central")
    f64 = f.astype(np.float64)
    for comp, axis in enumerate((2, 1, 0)):  # gx is d/dx = array axis 2
        want = ndimage.sobel(f64, axis=axis, mode="nearest") / 32.0
        assert np.abs(sob[..., comp] - want).max() < 1e-6
        ng = np.gradient(f64, axis=axis)
        inner = (slice(1, -1),) * 3
        assert np.abs(cen[..., comp][inner] - ng[inner]).max() < 1e-6


# ------------------------------------------------------------------------------------
# render() vs reference
# ------------------------------------------------------------------------------------


COMPOSITE = [(f, c, s) for f in ("zoh", "trilinear") for c in ("pre", "post") for s in (False, True)]


@pytest.mark.parametrize("angles", ANGLES)
@pytest.mark.parametrize("filt,classification,shading", COMPOSITE)
@pytest.mark.parametrize("name", list(VOLS))
def test_composite_matches_reference(vols, name, angles, filt, classification, shading):
    vol = vols[name]
    tf = _colour_tf(*(vol.stats[k] for k in ("vmin", "vmax")))
    grad = "sobel" if ANGLES.index(angles) % 2 else "central"
    p = RenderParams(*angles, filter=filt, classification=classification, shading=shading, tf=tf, gradient=grad)
    err, fast, _ = _compare(vol, p)
    assert fast.image[..., 3].max() > 0.3  # the scene is not empty
    assert err <= TOL, f"max |render - reference| = {err:.3g}"


@pytest.mark.parametrize("angles", ANGLES)
@pytest.mark.parametrize("mode", ["mip", "minip", "average"])
@pytest.mark.parametrize("filt", ["zoh", "trilinear"])
@pytest.mark.parametrize("name", list(VOLS))
def test_projections_match_reference(vols, name, angles, mode, filt):
    err, fast, _ = _compare(vols[name], RenderParams(*angles, mode=mode, filter=filt))
    assert err <= TOL, f"max |render - reference| = {err:.3g}"


@pytest.mark.parametrize("tf", ["grey", "mri_head", "mip_like"])
@pytest.mark.parametrize("angles", [(37, -61, 123), (170, -95, 135)])
def test_presets_match_reference(vols, tf, angles):
    for cl in ("pre", "post"):
        err, _, _ = _compare(vols["shepp24_f32"], RenderParams(*angles, classification=cl, shading=True, tf=tf))
        assert err <= TOL


@pytest.mark.parametrize("ert", [0.3, 0.75])
@pytest.mark.parametrize("classification", ["pre", "post"])
def test_early_ray_termination_matches_reference(vols, ert, classification):
    vol = vols["sphere24_f32"]
    tf = _colour_tf(0.0, 1.0)
    p = RenderParams(20, -35, 110, classification=classification, tf=tf, ert=ert)
    err, fast, _ = _compare(vol, p)
    assert err <= TOL
    full, _, _ = _compare(vol, p.with_(ert=1.0))
    assert full <= TOL


OCTREE_TF = TransferFunction(((0.0, 0, 0, 0, 0), (0.45, 0.9, 0.5, 0.2, 0.0), (1.0, 1.0, 0.9, 0.8, 0.6)), name="octree-test")


def _octree_cases():
    for name in ("sphere24_f32", "shepp24_f32"):
        for angles in [(0, 0, 0), (37, -61, 123), (-150, 100, 200)]:
            for octree in ("on", "off"):
                for filt, cl, sh in COMPOSITE:
                    # the sphere has homogeneous opaque leaves (value 1 inside); shepp24 has none
                    yield pytest.param(name, angles, octree, filt, cl, sh)


@pytest.mark.parametrize("name,angles,octree,filt,classification,shading", list(_octree_cases()))
def test_octree_skipping_matches_reference(vols, name, angles, octree, filt, classification, shading):
    """Empty-space skipping at threshold 0 must not change the image."""
    p = RenderParams(*angles, filter=filt, classification=classification, shading=shading, tf=OCTREE_TF, octree=octree)
    err, fast, _ = _compare(vols[name], p)
    assert fast.info.get("octree_used", False) == (octree == "on")
    assert fast.image[..., 3].max() > 0.3
    assert err <= TOL, f"max |render - reference| = {err:.3g}"


def test_tolerance_is_meaningful(vols):
    """A half-degree change of view, or zoh for trilinear, is far outside TOL."""
    vol = vols["shepp24_f32"]
    tf = _colour_tf(0.0, 1.0)
    p = RenderParams(37, -61, 123, tf=tf)
    fast = render(vol, p).image
    off = ref.render_reference(vol, p.with_(rz=123.5)).image
    assert np.abs(fast - off).max() > 1e-2
    other = ref.render_reference(vol, p.with_(filter="zoh")).image
    assert np.abs(fast - other).max() > 1e-2


@pytest.mark.nojit
@pytest.mark.parametrize("angles", [(37, -61, 123), (170, -95, 135)])
def test_tiny_volume_all_scenes(angles):
    """6x7x8 volume, every scene kind: small enough for NUMBA_DISABLE_JIT=1."""
    rng = np.random.default_rng(3)
    vol = Volume(rng.random((6, 7, 8)).astype(np.float32))
    tf = _colour_tf(float(vol.data.min()), float(vol.data.max()))
    for filt in ("zoh", "trilinear"):
        for cl in ("pre", "post"):
            err, _, _ = _compare(vol, RenderParams(*angles, filter=filt, classification=cl, shading=True, tf=tf))
            assert err <= TOL
        for mode in ("mip", "average"):
            err, _, _ = _compare(vol, RenderParams(*angles, mode=mode, filter=filt))
            assert err <= TOL


@pytest.mark.nojit
@pytest.mark.parametrize("angles", [(37, -61, 123), (170, -95, 135)])
def test_tiny_integer_volume_classified_per_corner(angles):
    """6x7x8 uint8 volume, pre-classified: the per-value table path (each corner classified,
    and shaded, through tables; the SIMD blend of renderer._kernels.lanes, or its Python
    fallback without the JIT) against the scipy reference."""
    rng = np.random.default_rng(4)
    vol = Volume((rng.random((6, 7, 8)) * 255).astype(np.uint8))
    tf = _colour_tf(float(vol.data.min()), float(vol.data.max()))
    for filt in ("zoh", "trilinear"):
        for shading in (False, True):
            err, _, _ = _compare(vol, RenderParams(*angles, filter=filt, classification="pre", shading=shading, tf=tf))
            assert err <= TOL


# anisotropic spacing and sampling != 1 (the virtual grid differs from the data grid)
GRIDS = [((1.0, 1.0, 1.0), 2.0), ((1.0, 1.0, 1.0), 0.5), ((2.0, 1.0, 1.0), 1.0), ((1.0, 0.7, 1.3), 1.0), ((2.5, 1.0, 1.0), 1.5)]
#: grids whose exact sample points include exact zoh ties (a coordinate = k + 1/2): zoh on
#: them is tested separately in test_zoh_exact_ties_follow_the_floor_rule
TIED = {((1.0, 1.0, 1.0), 0.5), ((1.0, 0.7, 1.3), 1.0), ((2.5, 1.0, 1.0), 1.5)}
GRID_SCENES = [
    {"classification": "pre", "shading": True},
    {"classification": "post", "shading": True},
    {"mode": "mip"},
    {"mode": "average"},
]


def _ties(res) -> int:
    """Samples of a reference render whose exact point is an exact zoh tie."""
    return int((np.abs(res.p - np.floor(res.p) - 0.5) < 1e-9).any(axis=1).sum())


@pytest.mark.parametrize(
    "spacing,sampling,angles,filt",
    [
        (sp, sm, ang, f)
        for sp, sm in GRIDS
        for ang in [(0, 0, 0), (37, -61, 123), (170, -95, 135)]
        for f in ("zoh", "trilinear")
        if not (f == "zoh" and (sp, sm) in TIED)
    ],
)
def test_virtual_grid_matches_reference(spacing, sampling, angles, filt):
    vol = Volume(shepp_logan(16), spacing=spacing)
    tf = _colour_tf(0.0, 1.0)
    worst = 0.0
    for scene in GRID_SCENES:
        err, _, slow = _compare(vol, RenderParams(*angles, filter=filt, sampling=sampling, tf=tf, **scene))
        if filt == "zoh":
            assert _ties(slow) == 0
        worst = max(worst, err)
    assert worst <= TOL, f"max |render - reference| = {worst:.3g}"


@pytest.mark.parametrize(
    "spacing,sampling,angles",
    [((1.0, 1.0, 1.0), 0.5, (45, 0, 0)), ((1.5, 1.0, 3.0), 0.5, (90, 0, 0)), ((1.0, 0.5, 1.0), 1.5, (0, 0, 0))],
)
def test_zoh_exact_ties_follow_the_floor_rule(spacing, sampling, angles):
    rng = np.random.default_rng(0)
    vol = Volume(rng.random((16, 16, 16)).astype(np.float32), spacing=spacing)
    err, _, slow = _compare(vol, RenderParams(*angles, mode="average", filter="zoh", sampling=sampling))
    assert _ties(slow) > 100
    assert err <= TOL, f"max |render - reference| = {err:.3g}"
