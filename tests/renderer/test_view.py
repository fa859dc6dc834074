"""The permutation and the view geometry (renderer/view.py): bijection, bounds, exactness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from renderer.view import (
    PERM_DISPLACEMENT_BOUND, View, axis_shear, data_to_screen, displacement_bound, make_geometry, owner_bound, permute,
    reduce_angle,
    rotation_matrix, screen_to_data, unpermute,
)
from tests.conftest import SHAPES, SPECIAL_ANGLES, angle_triples


def grid_points(shape_zyx):
    nz, ny, nx = shape_zyx
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=-1)


def check_bijection(shape, angles):
    g = make_geometry(shape, View(*angles))
    q = grid_points(shape)
    s = permute(g, q)
    # one screen voxel per object voxel, none twice
    assert np.unique(s, axis=0).shape[0] == q.shape[0], angles
    # exactly invertible
    assert np.array_equal(unpermute(g, s), q), angles
    # nothing clipped by the screen box
    assert (s >= 0).all() and (s < g.ns).all(), (angles, s.min(0), s.max(0), g.ns)
    # never farther from the exact rotation than the a-priori bound
    disp = np.linalg.norm(s - data_to_screen(g, q.astype(float)), axis=1)
    assert disp.max() <= PERM_DISPLACEMENT_BOUND, (angles, disp.max())
    # and within this view's own (tighter) bound
    assert disp.max() <= displacement_bound(g.view.shears()) + 1e-9, (angles, disp.max())
    # each voxel's owner within owner_bound of the screen voxel's exact virtual point, in
    # every coordinate: the kernel clips rays to the owned box grown by it
    virt = s @ g.virt_affine[:, :3].T + g.virt_affine[:, 3]
    off = np.abs(q - virt).max()
    assert off <= owner_bound(g.view) + 1e-9, (angles, off, owner_bound(g.view))
    assert g.own_margin >= owner_bound(g.view)
    return disp.max()


@pytest.mark.parametrize("shape", SHAPES)
def test_bijection_special_angles(shape):
    worst = max(check_bijection(shape, a) for a in angle_triples())
    assert worst <= PERM_DISPLACEMENT_BOUND


def test_bijection_2000_random_triples(rng):
    shapes = ((7, 9, 11), (8, 8, 8), (5, 12, 3))
    worst = 0.0
    for i in range(2000):
        angles = tuple(rng.uniform(-720, 720, 3))
        worst = max(worst, check_bijection(shapes[i % 3], angles))
    # measured 2026-12-14: worst displacement ~2.6 voxels against the 6.35 bound
    assert worst < PERM_DISPLACEMENT_BOUND


def test_shear_factors_never_exceed_one():
    for a in SPECIAL_ANGLES + tuple(np.linspace(-400, 400, 1601)):
        s = axis_shear("z", 0, 1, a)
        assert abs(s.a) <= 1.0 and abs(s.b) <= 1.0, a
        assert -90.0 <= s.theta <= 90.0


def test_reduce_angle_exact():
    assert reduce_angle(1e6) == -80.0
    assert reduce_angle(360.0) == 0.0 and math.copysign(1, reduce_angle(-0.0)) == 1.0
    assert reduce_angle(180.0) == 180.0 and reduce_angle(-180.0) == 180.0
    assert reduce_angle(270.0) == -90.0
    assert reduce_angle(180.0 + 1e-9) < -179.0


def test_rotation_matrix_is_rotation_and_composes_in_order():
    R = rotation_matrix(30, 40, 50)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14) and np.isclose(np.linalg.det(R), 1.0)
    c, s = math.cos, math.sin
    t = np.radians([30, 40, 50])
    Rx = np.array([[1, 0, 0], [0, c(t[0]), -s(t[0])], [0, s(t[0]), c(t[0])]])
    Ry = np.array([[c(t[1]), 0, s(t[1])], [0, 1, 0], [-s(t[1]), 0, c(t[1])]])
    Rz = np.array([[c(t[2]), -s(t[2]), 0], [s(t[2]), c(t[2]), 0], [0, 0, 1]])
    assert np.allclose(R, Rz @ Ry @ Rx, atol=1e-14)
    # right-handed: +90 about z takes +x to +y
    assert np.array_equal(rotation_matrix(0, 0, 90) @ [1, 0, 0], [0, 1, 0])


@pytest.mark.parametrize("angles", [(90, 0, 0), (0, 90, 0), (0, 0, 90), (180, 90, 270), (-90, 360, 180)])
def test_multiples_of_90_permutation_is_exact_rotation(angles):
    shape = (6, 9, 4)
    g = make_geometry(shape, View(*angles))
    q = grid_points(shape)
    assert np.array_equal(permute(g, q), data_to_screen(g, q.astype(float)))
    # and the reconstruction point of each owned screen voxel is the voxel itself
    assert np.array_equal(screen_to_data(g, permute(g, q).astype(float)), q)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "x", None])
def test_bad_angles_raise(bad):
    with pytest.raises(ValueError, match="rx"):
        View(bad, 0, 0)


@pytest.mark.parametrize("shape", [(), (4,), (4, 4), (4, 4, 4, 1), (0, 4, 4)])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError):
        make_geometry(shape, View())


def test_screen_box_constant_scale():
    """fit=sphere: the screen box depends on the volume, not on the angle (up to one voxel of parity)."""
    sizes = {tuple(make_geometry((20, 30, 40), View(a, b, c, fit="sphere")).ns) for a, b, c in angle_triples()}
    arr = np.array(sorted(sizes))
    assert (arr.max(0) - arr.min(0) <= 1).all()


def test_norm2x2_is_the_largest_singular_value(rng):
    from renderer.view import norm2x2

    for m in list(rng.uniform(-2.0, 2.0, (500, 2, 2))) + [np.eye(2), np.zeros((2, 2)), np.array([[1.0, 1.0], [0.0, 1.0]])]:
        assert norm2x2(*m.ravel()) == pytest.approx(np.linalg.norm(m, 2), rel=1e-12, abs=1e-15)
