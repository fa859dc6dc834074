"""Fig. 2 of the seed paper, measured: one-pass zoh / trilinear resampling vs multipass shears.

Shapes: renderer.phantoms Sphere (radius 0.35 n) and Cube (half-edge 0.25 n + 0.3), both with
a 1-voxel linear edge ramp, centred 0.23, -0.17, 0.31 voxels off the volume centre.  The
offsets matter: phantoms.cube(32) has its ramp kinks exactly on voxel centres, so trilinear
interpolation reproduces it *exactly* (test_grid_aligned_cube_is_exact_for_trilinear) and
the comparison would be a foregone conclusion.

Metrics (renderer.accuracy): "point" = RMS over rays of the Fig. 2 image (sum along the ray
of |estimate - exact value| at each owned sample's exact point); "line" = RMS over rays of
|sum of estimates along the ray (step 1) - exact line integral|.  The line metric contains
the unit-step quadrature error common to all methods (0.02 rms for the sphere even at 90
degrees, where all three methods are exact point by point).

The one-pass estimates are the shipped warp kernel's own samples (renderer.accuracy.
kernel_samples); test_kernel_samples_equal_an_independent_sampler holds them to scipy's
map_coordinates / explicit rounding (tests/reference.py) at the same points.

Bounds are analytic, never numbers measured with this code (the earlier per-case RMS
ceilings, "1.1 x the value measured once", are gone): per sample, a zoh estimate is a voxel
value at distance |p - round(p)| from p and a trilinear one a convex combination of the
cell's corners, so |estimate - f(p)| <= L |p - round(p)| (zoh) and <= L sqrt(sum_a f_a (1 -
f_a)) (trilinear, f_a the cell fractions; Cauchy-Schwarz on the weights), with L the
shape's Lipschitz constant (sphere: 1 / width in the Euclidean norm; cube: each ramp has
slope <= 1 / width, so the L1 form sum_a |dp_a| and sum_a 2 f_a (1 - f_a)); and the error
is exactly 0 where the whole stencil lies where the shape is constant.

Findings the assertions pin down:
* trilinear < zoh and trilinear < multipass for the point error in every case;
* trilinear < zoh for line integrals in every case, and trilinear < multipass except for
  rotations about y: there both z-shears of the rotation (u = z) only move samples along
  the ray, which conserves every ray sum exactly, so the multipass line integral carries
  the error of one 1-D pass only and either can win (no order is asserted there);
* zoh vs multipass has no fixed order: for one-axis rotations multipass has the smaller
  point error, for generic three-axis views (9 passes) zoh is better, as in the paper.
"""

from __future__ import annotations

import numpy as np

import pytest
from scipy import integrate

from renderer import multipass
from renderer.accuracy import exact_line_integrals, kernel_samples, measure, owned_samples
from renderer.params import RenderParams
from renderer.phantoms import Cube, Sphere, cube, sphere
from renderer.pipeline import render
from renderer.view import View, make_geometry, screen_to_data
from renderer.volume import Volume
from tests import reference

OFFSET = np.array([0.23, -0.17, 0.31])
ABOUT_Y = (0, 30, 0)

VIEWS = [(30, 0, 0), (0, 30, 0), (0, 0, 30), (20, 35, 50), (100, -45, 170)]
#: (shape, n, angles)
CASES = [(name, n, angles) for name in ("sphere", "cube") for n in (32, 37, 40) for angles in VIEWS]


def make_shape(name: str, n: int):
    c = tuple((n - 1) / 2.0 + OFFSET)
    return Sphere(c, 0.35 * n) if name == "sphere" else Cube(c, 0.25 * n + 0.3)


@pytest.mark.parametrize("key", CASES, ids=lambda k: f"{k[0]}{k[1]}-{k[2]}")
def test_fig2_errors(key):
    name, n, angles = key
    shp = make_shape(name, n)
    acc = measure(shp, shp.volume((n, n, n)), View(*angles))
    print(f"\n{name} n={n} view={angles}\n{acc.table()}")
    st = acc.stats
    tri, zoh, mp = st["trilinear"], st["zoh"], st["multipass"]
    assert tri["point_rms"] < zoh["point_rms"]
    assert tri["point_rms"] < mp["point_rms"]
    assert tri["line_rms"] < zoh["line_rms"]
    if angles != ABOUT_Y:
        assert tri["line_rms"] < mp["line_rms"]
    for m in st:
        assert st[m]["point_rms"] > 0.0 and st[m]["line_rms"] > 0.0, m


def _lipschitz_bound(shape, p: np.ndarray, filt: str, n: int) -> np.ndarray:
    """Analytic bound on |estimate - shape.value(p)| per sample (see the module docstring)."""
    x = np.clip(p, 0.0, n - 1.0)  # clamp-to-edge: the shapes are 0 well inside the faces
    if filt == "zoh":
        d = np.abs(x - np.clip(np.floor(x + 0.5), 0, n - 1))
        per_axis_l1, l2sq = d, d * d
    else:
        f = x - np.floor(x)
        per_axis_l1, l2sq = 2.0 * f * (1.0 - f), f * (1.0 - f)
    if isinstance(shape, Sphere):
        return np.sqrt(l2sq.sum(-1)) / shape.width
    return per_axis_l1.sum(-1) / shape.width


def _constant_there(shape, p: np.ndarray, reach: float) -> np.ndarray:
    """Samples whose every stencil voxel (within ``reach`` of p) and p itself lie where the
    shape is constant (0 or 1), so that any correct sampler is exact there."""
    c = np.asarray(shape.centre)
    if isinstance(shape, Sphere):
        r = np.linalg.norm(p - c, axis=-1)
        return (r + reach < shape.radius - shape.width / 2.0) | (r - reach > shape.radius + shape.width / 2.0)
    d = np.abs(p - c)
    inside = np.all(d + reach < shape.half - shape.width / 2.0, axis=-1)
    outside = np.any(d - reach > shape.half + shape.width / 2.0, axis=-1)
    return inside | outside


@pytest.mark.parametrize("filt", ["zoh", "trilinear"])
@pytest.mark.parametrize("key", CASES, ids=lambda k: f"{k[0]}{k[1]}-{k[2]}")
def test_kernel_samples_within_analytic_bounds(key, filt):
    name, n, angles = key
    shp = make_shape(name, n)
    vol = shp.volume((n, n, n))  # float32: voxel values within 2^-25 of the exact ones
    geom = make_geometry(vol.shape, View(*angles))
    s, p = owned_samples(geom)
    err = np.abs(kernel_samples(vol, geom, filt, s) - shp.value(p))
    bound = _lipschitz_bound(shp, p, filt, n)
    assert np.all(err <= bound + 1e-7), (float((err - bound).max()), int((err > bound + 1e-7).sum()))
    flat = _constant_there(shp, p, 0.5 * np.sqrt(3.0) if filt == "zoh" else np.sqrt(3.0))
    assert flat.sum() > 0.5 * len(p)  # most samples are far from the surface ...
    # ... and exact there: zoh reads one voxel (0 or 1 exactly); trilinear's eight weights
    # sum to 1 only up to float64 rounding (a few 1e-16)
    assert np.all(err[flat] == 0.0) if filt == "zoh" else np.all(err[flat] <= 1e-12)
    assert err.max() > 0.05  # near the surface the estimates do err: the bound is not vacuous here


@pytest.mark.parametrize("angles", [(20, 35, 50), (100, -45, 170), (-150, 100, 200), (0, 0, 30)])
def test_kernel_samples_equal_an_independent_sampler(angles):
    """kernel_samples takes each sample out of the compositing kernel by prefix sums; it must
    give scipy's map_coordinates (trilinear) / explicit rounding (zoh) at the same points."""
    rng = np.random.default_rng(5)
    iso = rng.random((13, 13, 13)).astype(np.float32) * 4.0 - 1.0  # values of both signs, no structure
    geom = make_geometry(iso.shape, View(*angles))
    s, p = owned_samples(geom)
    assert np.abs(kernel_samples(iso, geom, "trilinear", s) - reference.trilinear(iso[..., None], p)[:, 0]).max() < 1e-12
    zoh = kernel_samples(iso, geom, "zoh", s)
    want = reference.nearest(iso[..., None], p)[:, 0]
    # a point exactly between two voxels (sin 30 = 1/2 makes many) rounds by evaluation order
    tie = np.any(np.abs(np.abs(p - np.floor(p)) - 0.5) < 1e-9, axis=-1)
    assert np.array_equal(zoh[~tie], want[~tie]) and (~tie).mean() > 0.8


@pytest.mark.parametrize("angles", [(0, 0, 0), (90, 0, 0), (90, 180, -90), (-90, 90, 180)])
@pytest.mark.parametrize("name", ["sphere", "cube"])
def test_axis_aligned_views_are_exact(name, angles):
    """Multiples of 90 degrees: every method samples on voxel centres (float64 volume)."""
    shp = make_shape(name, 33)
    acc = measure(shp, shp.volume((33, 33, 33), dtype=np.float64), View(*angles))
    for m in acc.stats:
        assert acc.stats[m]["point_max"] < 1e-9, m
    # the line errors are the unit-step quadrature error only, the same for all methods
    assert np.allclose(acc.line_error["zoh"], acc.line_error["multipass"], atol=1e-9)


def test_grid_aligned_cube_is_exact_for_trilinear():
    vol, shp = cube(32)  # ramp kinks at integer positions: trilinear reproduces it
    acc = measure(shp, vol.astype(np.float64), View(20, 35, 50), methods=("trilinear",))
    assert acc.stats["trilinear"]["point_max"] < 1e-9


@pytest.mark.parametrize("name", ["sphere", "cube"])
def test_exact_line_integrals_against_quad(name):
    shp = make_shape(name, 32)
    geom = make_geometry((32, 32, 32), View(20, 35, 50))
    rng = np.random.default_rng(11)
    c = geom.c_s
    sx = np.rint(c[0] + rng.uniform(-14, 14, 12))
    sy = np.rint(c[1] + rng.uniform(-14, 14, 12))
    got = exact_line_integrals(shp, geom, sx, sy)
    for i in range(len(sx)):
        def f(t, i=i):
            s = np.array([[sx[i], sy[i], t]])
            p = screen_to_data(geom, s)
            return float(shp.value(p)[0])
        # unit pieces, so that adaptive quad cannot step over a grazed corner
        t0 = np.floor(c[2]) - 40
        want = sum(integrate.quad(f, t0 + k, t0 + k + 1, limit=100, epsabs=1e-12)[0] for k in range(80))
        assert abs(got[i] - want) < 1e-7, (i, got[i], want)
    assert got.max() > 10.0  # the rays do cross the shape


# ------------------------------------------------------------------------------------
# the multipass baseline itself
# ------------------------------------------------------------------------------------

ANGLES = [(30, 0, 0), (20, 35, 50), (100, -45, 170), (-150, 100, 200), (0, 90, 0)]


@pytest.mark.parametrize("angles", ANGLES)
def test_multipass_conserves_the_sum(angles):
    """Every 1-D linear shear at unit spacing conserves the sum: nothing is clipped."""
    rng = np.random.default_rng(2)
    vol = rng.random((9, 20, 14)) + 0.5  # nonzero up to the faces
    geom = make_geometry(vol.shape, View(*angles))
    M = multipass.rotate(vol, geom)
    assert M.shape == tuple(geom.ns[::-1])
    assert abs(M.sum() - vol.sum()) < 1e-9 * vol.sum()


@pytest.mark.parametrize("angles", ANGLES)
def test_multipass_is_exact_for_linear_fields(angles):
    """Linear interpolation is exact on linear data, so the shear passes are too (away from
    the faces, where the zero extension enters)."""
    shape = (20, 33, 27)
    z, y, x = np.meshgrid(*(np.arange(k) for k in shape), indexing="ij")
    lin = lambda p: 0.3 * p[..., 0] - 0.7 * p[..., 1] + 0.2 * p[..., 2] + 5.0  # noqa: E731
    vol = lin(np.stack([x, y, z], -1).astype(np.float64))
    geom = make_geometry(shape, View(*angles))
    M = multipass.rotate(vol, geom)
    s, p = owned_samples(geom)
    central = np.linalg.norm(p - geom.cv, axis=-1) < 4.0
    assert central.sum() > 200
    est = M[s[:, 2], s[:, 1], s[:, 0]]
    assert np.abs(est - lin(p))[central].max() < 1e-10


def test_multipass_smooth_field_close_to_trilinear():
    """On a smooth Gaussian (sigma 5) in the interior: the kernel's trilinear samples obey the
    tensor-product interpolation bound (h^2 / 8) sum_a max |d^2 f / dx_a^2| <= 3 / (8 sigma^2)
    = 0.015 (|d^2 f / dx_a^2| <= f / sigma^2 <= 1 / sigma^2), and multipass (nine compounded
    1-D passes, each with an error of the same order) is the worse of the two."""
    shape = (20, 33, 27)
    z, y, x = np.meshgrid(*(np.arange(k) for k in shape), indexing="ij")
    c = np.array([13.3, 16.1, 9.7])
    f = lambda p: np.exp(-np.sum((p - c) ** 2, -1) / 50.0)  # noqa: E731
    vol = f(np.stack([x, y, z], -1).astype(np.float64))
    geom = make_geometry(shape, View(20, 35, 50))
    M = multipass.rotate(vol, geom)
    s, p = owned_samples(geom)
    inner = np.all((p > 1) & (p < np.array(shape[::-1]) - 2), -1)
    e_mp = np.abs(M[s[:, 2], s[:, 1], s[:, 0]] - f(p))[inner].max()
    e_tri = np.abs(kernel_samples(vol, geom, "trilinear", s) - f(p))[inner].max()
    sigma2 = 25.0  # exp(-r^2 / 50) = exp(-r^2 / (2 sigma^2))
    assert e_tri <= 3.0 / (8.0 * sigma2)
    assert e_tri < e_mp


@pytest.mark.nojit
@pytest.mark.parametrize("kw", [{}, {"classification": "post", "shading": True, "normals": "exact"}, {"mode": "mip"}])
def test_multipass_image_equals_render_when_axis_aligned(kw):
    """At 90-degree views all shears are integral: the multipass image is the renderer's."""
    vol = Volume(sphere(8)[0])
    p = RenderParams(90, 0, -90, tf="mri_head", **kw)
    assert np.abs(multipass.render(vol, p) - render(vol, p).image).max() < 1e-6


def test_multipass_image_close_to_render():
    vol = Volume(sphere(24)[0])
    p = RenderParams(37, -61, 123, tf="mri_head")
    d = np.abs(multipass.render(vol, p) - render(vol, p).image)
    assert d.mean() < 0.02
