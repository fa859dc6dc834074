"""Identities: 90-degree rotations are exact axis permutations; a sphere's MIP is the same
from every side; early ray termination stays within its stated bound."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from renderer.params import RenderParams
from renderer.phantoms import Sphere
from renderer.pipeline import render
from renderer.transfer import ramp
from renderer.view import rotation_matrix
from renderer.volume import Volume


def rotate_volume_exactly(vol: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The array seen unrotated that equals ``vol`` seen through the signed permutation R.

    Output voxel p' (x y z) takes input voxel p = R^T (p' - c') + c: pure index shuffling.
    """
    n = np.array(vol.shape[::-1])
    n2 = np.abs(R) @ n
    c, c2 = (n - 1) / 2.0, (n2 - 1) / 2.0
    z, y, x = np.meshgrid(*[np.arange(int(k)) for k in n2[::-1]], indexing="ij")
    p2 = np.stack([x, y, z], -1).astype(float)
    p = (p2 - c2) @ R + c  # row-vector form of R^T (p2 - c2) + c
    i = np.rint(p).astype(int)
    assert np.allclose(p, i)
    return vol[i[..., 2], i[..., 1], i[..., 0]]


QUARTERS = [a for a in itertools.product((0, 90, 180, 270, -90, 360), repeat=3)][::7]


@pytest.mark.parametrize("angles", QUARTERS)
@pytest.mark.parametrize("filt,cls,shading", [("trilinear", "pre", True), ("zoh", "post", False), ("trilinear", "post", True)])
def test_quarter_turns_are_axis_permutations(angles, filt, cls, shading, rng):
    data = rng.uniform(0, 1, (7, 10, 13)).astype(np.float32)
    data[2:5, 3:8, 4:9] += 1.0
    # exact normals: the quantised directions are not symmetric under axis permutations
    p = RenderParams(*angles, filter=filt, classification=cls, shading=shading, tf="mri_head", normals="exact")
    R = rotation_matrix(*angles)
    rotated = render(Volume(data), p)
    moved = Volume(np.ascontiguousarray(rotate_volume_exactly(data, R)))
    # tf placed by percentiles: identical for the shuffled array (same values)
    direct = render(moved, p.with_(rx=0, ry=0, rz=0))
    assert rotated.image.shape == direct.image.shape
    # shading uses the gradient of the shuffled array: same numbers, permuted; 1e-6 covers
    # float32 reassociation of the light direction only
    assert np.abs(rotated.image - direct.image).max() <= 1e-6


def test_rz_90_is_a_clockwise_quarter_turn_of_the_picture(rng):
    """Screen y points down, so +90 about z moves +x to +y: the picture turns clockwise."""
    data = rng.uniform(0, 1, (9, 11, 11)).astype(np.float32)
    a = render(Volume(data), RenderParams(0, 0, 0, tf="grey")).image
    b = render(Volume(data), RenderParams(0, 0, 90, tf="grey")).image
    assert a.shape == b.shape
    assert np.abs(np.rot90(a, k=-1) - b).max() <= 1e-6


@pytest.mark.parametrize("angles", [(0, 0, 0), (37, 0, 0), (0, 61, 0), (20, 35, 50), (100, -45, 170), (89.999999, 0, 180.000001)])
def test_mip_of_centred_sphere_matches_analytic_at_every_angle(angles):
    """MIP of a centred sphere is f(d) with d the pixel's distance from the projected centre.

    Bound: trilinear error of the edge ramp (width 2) is <= 1/8 of its slope change (1/2)
    per kink = 0.0625 in 1-D, at most twice that where both kinks are near, plus the
    sample-spacing loss (closest sample within 1/2 voxel of the closest point): <= 0.15.
    """
    n = 31
    c = (n - 1) / 2.0
    shp = Sphere((c, c, c), 9.0, 2.0)
    vol = Volume(shp.volume((n, n, n)))
    res = render(vol, RenderParams(*angles, mode="mip"))
    g = res.geometry
    rows, cols = np.mgrid[0 : g.image_shape[0], 0 : g.image_shape[1]]
    d = np.hypot(cols - g.c_s[0], rows - g.c_s[1])
    expect = shp.value(np.stack([c + d, np.full_like(d, c), np.full_like(d, c)], -1))
    got = res.image[..., 0]
    assert np.abs(got - expect).max() <= 0.15
    assert np.abs(got - expect).mean() <= 0.005


@pytest.mark.parametrize("ert", [0.5, 0.9, 0.99])
def test_early_ray_termination_bounded_by_its_threshold(ert, rng):
    """Stopping at alpha >= t leaves at most (1 - t) of the ray unseen, per channel."""
    data = rng.uniform(0, 1, (16, 16, 16)).astype(np.float32)
    p = RenderParams(20, 30, 40, tf=ramp(0.0, 0.5, 0.6, 0.0, 1.0))
    p = p.with_(octree="off")  # count samples without the octree's skipping
    exact = render(Volume(data), p.with_(ert=1.0))
    early = render(Volume(data), p.with_(ert=ert))
    assert early.samples < exact.samples
    assert np.abs(early.image - exact.image).max() <= 1.0 - ert + 1e-6
    assert f"{ert:g}" in early.stage("warp_composite").why
