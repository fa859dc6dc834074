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

Bounds: every RMS below is asserted <= 1.1 x the value measured once with this code
(numpy 2, float32 volumes), recorded in MEASURED as (point rms, line rms).

Findings the assertions pin down:
* trilinear < zoh and trilinear < multipass for the point error in every case;
* trilinear < zoh for line integrals in every case, and trilinear < multipass except for
  rotations about y: there both z-shears of the rotation (u = z) only move samples along
  the ray, which conserves every ray sum exactly, so the multipass line integral carries
  the error of one 1-D pass only; measured the two are within 15 % (either can win);
* zoh vs multipass has no fixed order: for one-axis rotations multipass has the smaller
  point error, for generic three-axis views (9 passes) zoh is better, as in the paper.
"""

from __future__ import annotations

import numpy as np

from renderer.view import screen_to_data
import pytest
from scipy import integrate

from renderer import multipass
from renderer.accuracy import exact_line_integrals, measure, owned_samples, sample_trilinear
from renderer.phantoms import Cube, Sphere, cube, sphere
from renderer.pipeline import RenderParams, render
from renderer.view import View, make_geometry
from renderer.volume import Volume

OFFSET = np.array([0.23, -0.17, 0.31])
ABOUT_Y = (0, 30, 0)

# (shape, n, angles): {method: (point rms, line rms)}, measured once
MEASURED = {
    ('sphere', 32, (30, 0, 0)): {'zoh': (0.4489, 0.2255), 'trilinear': (0.2461, 0.1017), 'multipass': (0.3344, 0.1592)},
    ('sphere', 32, (0, 30, 0)): {'zoh': (0.4524, 0.2711), 'trilinear': (0.2488, 0.1028), 'multipass': (0.3170, 0.1042)},
    ('sphere', 32, (0, 0, 30)): {'zoh': (0.6650, 0.6651), 'trilinear': (0.3539, 0.2084), 'multipass': (0.4489, 0.2632)},
    ('sphere', 32, (20, 35, 50)): {'zoh': (0.5016, 0.1951), 'trilinear': (0.3109, 0.1453), 'multipass': (0.7020, 0.3434)},
    ('sphere', 32, (100, -45, 170)): {'zoh': (0.5605, 0.2334), 'trilinear': (0.3261, 0.1543), 'multipass': (0.7632, 0.3777)},
    ('sphere', 37, (30, 0, 0)): {'zoh': (0.4602, 0.2796), 'trilinear': (0.2518, 0.1060), 'multipass': (0.3545, 0.1612)},
    ('sphere', 37, (0, 30, 0)): {'zoh': (0.4697, 0.2842), 'trilinear': (0.2568, 0.1062), 'multipass': (0.3423, 0.1205)},
    ('sphere', 37, (0, 0, 30)): {'zoh': (0.7167, 0.7166), 'trilinear': (0.3555, 0.2037), 'multipass': (0.4660, 0.2622)},
    ('sphere', 37, (20, 35, 50)): {'zoh': (0.5273, 0.1928), 'trilinear': (0.3242, 0.1518), 'multipass': (0.7282, 0.3512)},
    ('sphere', 37, (100, -45, 170)): {'zoh': (0.5542, 0.2196), 'trilinear': (0.3305, 0.1524), 'multipass': (0.7822, 0.3772)},
    ('sphere', 40, (30, 0, 0)): {'zoh': (0.4536, 0.2335), 'trilinear': (0.2597, 0.1086), 'multipass': (0.3584, 0.1639)},
    ('sphere', 40, (0, 30, 0)): {'zoh': (0.4669, 0.2691), 'trilinear': (0.2564, 0.1063), 'multipass': (0.3307, 0.1159)},
    ('sphere', 40, (0, 0, 30)): {'zoh': (0.6901, 0.6902), 'trilinear': (0.3621, 0.2009), 'multipass': (0.4633, 0.2555)},
    ('sphere', 40, (20, 35, 50)): {'zoh': (0.5462, 0.1939), 'trilinear': (0.3197, 0.1483), 'multipass': (0.7310, 0.3511)},
    ('sphere', 40, (100, -45, 170)): {'zoh': (0.5526, 0.2272), 'trilinear': (0.3314, 0.1555), 'multipass': (0.7873, 0.3782)},
    ('cube', 32, (30, 0, 0)): {'zoh': (0.3809, 0.2314), 'trilinear': (0.2609, 0.0422), 'multipass': (0.3212, 0.0845)},
    ('cube', 32, (0, 30, 0)): {'zoh': (0.3875, 0.2467), 'trilinear': (0.2535, 0.0409), 'multipass': (0.3140, 0.0361)},
    ('cube', 32, (0, 0, 30)): {'zoh': (1.1505, 1.1505), 'trilinear': (0.6498, 0.6498), 'multipass': (0.7426, 0.7426)},
    ('cube', 32, (20, 35, 50)): {'zoh': (0.4918, 0.1689), 'trilinear': (0.3274, 0.0789), 'multipass': (0.6821, 0.1994)},
    ('cube', 32, (100, -45, 170)): {'zoh': (0.5574, 0.2039), 'trilinear': (0.3712, 0.1484), 'multipass': (0.7931, 0.3242)},
    ('cube', 37, (30, 0, 0)): {'zoh': (0.3966, 0.1953), 'trilinear': (0.2669, 0.0318), 'multipass': (0.3424, 0.0664)},
    ('cube', 37, (0, 30, 0)): {'zoh': (0.4058, 0.2001), 'trilinear': (0.2996, 0.0374), 'multipass': (0.3663, 0.0424)},
    ('cube', 37, (0, 0, 30)): {'zoh': (1.1582, 1.1582), 'trilinear': (0.5898, 0.5898), 'multipass': (0.7366, 0.7366)},
    ('cube', 37, (20, 35, 50)): {'zoh': (0.4976, 0.1621), 'trilinear': (0.3304, 0.0640), 'multipass': (0.7033, 0.1839)},
    ('cube', 37, (100, -45, 170)): {'zoh': (0.5871, 0.2131), 'trilinear': (0.3979, 0.1658), 'multipass': (0.8085, 0.3324)},
    ('cube', 40, (30, 0, 0)): {'zoh': (0.3860, 0.1969), 'trilinear': (0.2574, 0.0384), 'multipass': (0.3211, 0.0737)},
    ('cube', 40, (0, 30, 0)): {'zoh': (0.3844, 0.1945), 'trilinear': (0.2529, 0.0414), 'multipass': (0.3174, 0.0411)},
    ('cube', 40, (0, 0, 30)): {'zoh': (1.2742, 1.2742), 'trilinear': (0.7297, 0.7297), 'multipass': (0.8386, 0.8386)},
    ('cube', 40, (20, 35, 50)): {'zoh': (0.4888, 0.1724), 'trilinear': (0.3315, 0.0718), 'multipass': (0.6904, 0.1790)},
    ('cube', 40, (100, -45, 170)): {'zoh': (0.5892, 0.1825), 'trilinear': (0.3695, 0.1301), 'multipass': (0.7980, 0.2977)},
}


def make_shape(name: str, n: int):
    c = tuple((n - 1) / 2.0 + OFFSET)
    return Sphere(c, 0.35 * n) if name == "sphere" else Cube(c, 0.25 * n + 0.3)


@pytest.mark.parametrize("key", list(MEASURED), ids=lambda k: f"{k[0]}{k[1]}-{k[2]}")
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
    if angles == ABOUT_Y:
        assert abs(tri["line_rms"] / mp["line_rms"] - 1.0) < 0.15
    else:
        assert tri["line_rms"] < mp["line_rms"]
    for m, (p_rms, l_rms) in MEASURED[key].items():
        assert st[m]["point_rms"] <= 1.1 * p_rms, m
        assert st[m]["line_rms"] <= 1.1 * l_rms, m
        assert st[m]["point_rms"] > 0.0 and st[m]["line_rms"] > 0.0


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
    """On a smooth Gaussian (sigma 5) multipass and one-pass trilinear agree to a few 1e-2
    in the interior; multipass is the worse of the two (measured 0.034 vs 0.014 max)."""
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
    e_tri = np.abs(sample_trilinear(vol, p) - f(p))[inner].max()
    assert e_tri < e_mp < 0.04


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
