"""Anisotropic spacing: a sphere that is round in millimetres, stored on a (2, 1, 1) mm grid
(half as many voxels along z), renders round at every angle.

The silhouette (composite: alpha > 0.5; MIP: grey > 0.5) is compared with a disc of the
sphere's radius by its area (equivalent radius ``sqrt(A / pi)``) and its second moments
(axis ratio ``sqrt(lambda_max / lambda_min)`` of the pixel covariance), and with the render of
an isotropic sphere of the same radius in mm.  The same voxels rendered as if isotropic
(spacing ignored) give a 2:1 ellipse, so the test can tell.

Measured on 16 x 32 x 32 at spacing (2, 1, 1), radius 11 mm (virtual grid h = 1 mm = 1 px):
MIP and post-classified composite: axis ratio <= 1.024, equivalent radius 10.94..11.03 px;
pre-classified composite: axis ratio <= 1.053, equivalent radius up to 11.53 px (it
interpolates classified opacity, which widens the edge by up to half a voxel, i.e. 1 mm
along z); spacing ignored: axis ratio 2.17 at rx = 90.
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer.pipeline import render
from renderer.transfer import TransferFunction
from renderer.volume import Volume

RADIUS_MM = 11.0
EDGE_MM = 3.0
ANGLES = ((0, 0, 0), (90, 0, 0), (0, 90, 0), (45, 0, 0), (30, 60, 0), (60, 30, 45), (135, -30, 10))
# opaque wherever the (interpolated) value reaches 0.5: the 0.5 isosurface is the sphere
SOLID = TransferFunction(((0.0, 1, 1, 1, 0.0), (0.499, 1, 1, 1, 0.0), (0.501, 1, 1, 1, 1.0)), name="solid")


def sphere_mm(shape_zyx, spacing_zyx, radius, width=EDGE_MM):
    """Value 1 inside ``radius`` mm, 0 outside, linear over ``width`` mm; 0.5 at the radius."""
    idx = np.indices(shape_zyx).astype(np.float64)
    c = (np.array(shape_zyx) - 1) / 2.0
    r = np.sqrt(sum(((idx[i] - c[i]) * spacing_zyx[i]) ** 2 for i in range(3)))
    return np.clip((radius + width / 2.0 - r) / width, 0.0, 1.0).astype(np.float32)


ANISO = Volume(sphere_mm((16, 32, 32), (2.0, 1.0, 1.0), RADIUS_MM), (2.0, 1.0, 1.0), name="aniso")
ISO = Volume(sphere_mm((32, 32, 32), (1.0, 1.0, 1.0), RADIUS_MM), (1.0, 1.0, 1.0), name="iso")


def silhouette(vol, angle, mode, classification="pre"):
    res = render(vol, rx=angle[0], ry=angle[1], rz=angle[2], mode=mode, tf=SOLID, classification=classification)
    assert res.geometry.h == 1.0  # one pixel is one millimetre
    img = res.image
    return img[..., 3] > 0.5 if mode == "composite" else img[..., 0] > 0.5


def disc_stats(mask):
    """(equivalent radius, axis ratio) of a pixel mask."""
    ys, xs = np.nonzero(mask)
    area = float(mask.sum())
    ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]).astype(np.float64), bias=True))
    return float(np.sqrt(area / np.pi)), float(np.sqrt(ev[1] / ev[0]))


# (mode, classification, max axis ratio, max |r_eq - R| px, max |r_eq - r_eq(isotropic)| px)
CASES = [("mip", "pre", 1.04, 0.3, 0.25), ("composite", "post", 1.04, 0.3, 0.25), ("composite", "pre", 1.08, 0.9, 0.5)]


@pytest.mark.parametrize("mode,classification,max_ratio,max_dr,max_diso", CASES)
def test_anisotropic_sphere_is_round_at_every_angle(mode, classification, max_ratio, max_dr, max_diso):
    for angle in ANGLES:
        r_eq, ratio = disc_stats(silhouette(ANISO, angle, mode, classification))
        assert ratio <= max_ratio, (angle, ratio)
        assert abs(r_eq - RADIUS_MM) <= max_dr, (angle, r_eq)
        r_iso, _ = disc_stats(silhouette(ISO, angle, mode, classification))
        # the same size as the isotropic sphere of the same radius in mm
        assert abs(r_eq - r_iso) <= max_diso, (angle, r_eq, r_iso)


@pytest.mark.parametrize("mode", ["mip", "composite"])
def test_ignoring_the_spacing_would_be_caught(mode):
    wrong = Volume(ANISO.data, (1.0, 1.0, 1.0))
    _, ratio = disc_stats(silhouette(wrong, (90, 0, 0), mode))
    assert ratio > 1.8  # a 2:1 ellipse: the roundness test above is not vacuous
    _, ratio = disc_stats(silhouette(wrong, (30, 60, 0), mode))
    assert ratio > 1.3
