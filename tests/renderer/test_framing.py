"""Framing (renderer/view.py conventions): fit=extent (the default) and zoom.

Independent checks, not the code's own output:
* identity: a fit=extent frame (any zoom) is the fit=sphere frame cropped at the offset of
  the two screen origins, bit for bit (the framings differ by an integer translation of the
  screen, so every sample is the same float computation); the pixels the crop drops at
  zoom 1 are empty (nothing of the volume is clipped);
* geometry: at axis views a box phantom filling its whole array is opaque up to at most
  EDGE_PX pixels from every image border (the analytic extent is the array's face; the
  stated slack is the view's permutation margin, 1 voxel at multiples of 90 degrees, plus
  one voxel of parity);
* work: at zoom 2 the warp samples exactly the voxels that :func:`renderer.view.permute`
  puts inside the zoomed screen box (cropped regions are not rendered).
"""

from __future__ import annotations

import numpy as np
import pytest

from renderer import bricks
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan
from renderer.pipeline import render
from renderer.view import View, make_geometry, permute
from renderer.volume import Volume

EDGE_PX = 2
SHAPE = (20, 30, 40)  # z, y, x: every axis a different length


def _crop(sphere_img, g_sphere, g_fit, rows, cols):
    dx, dy = (int(a - b) for a, b in zip(g_sphere.o_s[:2], g_fit.o_s[:2]))
    return sphere_img[dy:dy + rows, dx:dx + cols], (dy, dx)


def _phantom():
    return Volume((shepp_logan(32)[:, :, 4:28] * 200).astype(np.uint8))


@pytest.mark.parametrize("angles", [(0, 0, 0), (90, 0, 0), (0, 90, 0), (30, -20, 75), (100, -45, 170)])
@pytest.mark.parametrize("zoom", [1.0, 2.0, 1.7])
def test_extent_frame_is_the_sphere_frame_cropped(angles, zoom):
    vol = _phantom()
    base = dict(tf="grey", shading=True)
    sph = render(vol, RenderParams(*angles, fit="sphere", **base))
    fit = render(vol, RenderParams(*angles, zoom=zoom, **base))
    rows, cols = fit.image.shape[:2]
    assert rows < sph.image.shape[0] and cols < sph.image.shape[1]
    crop, (dy, dx) = _crop(sph.image, sph.geometry, fit.geometry, rows, cols)
    assert dy >= 0 and dx >= 0 and crop.shape == fit.image.shape
    assert np.array_equal(crop, fit.image)
    if zoom == 1.0:
        outside = sph.image.copy()
        outside[dy:dy + rows, dx:dx + cols] = 0
        assert not outside.any(), "fit=extent clipped part of the volume"
        assert fit.samples == sph.samples


def test_bricked_extent_frame_is_the_sphere_frame_cropped():
    vol = _phantom()
    p = RenderParams(30, -20, 75, mode="mip")
    sph = bricks.render_bricked(vol, p.with_(fit="sphere"), 2)
    fit = bricks.render_bricked(vol, p.with_(zoom=1.5), 2)
    crop, _ = _crop(sph.image, sph.geometry, fit.geometry, *fit.image.shape[:2])
    assert np.array_equal(crop, fit.image)


@pytest.mark.parametrize("angles", [(0, 0, 0), (90, 0, 0), (0, 90, 0), (0, 0, 90), (90, 90, 0), (180, 0, 0)])
def test_zoom_1_axis_views_show_a_box_edge_to_edge(angles):
    """The box's opaque extent reaches within EDGE_PX of every border, and its projected
    face (whose size the rotation matrix gives exactly) is all there."""
    z, y, x = np.indices(SHAPE)
    data = (50 + (7 * x + 13 * y + 3 * z) % 200).astype(np.uint8)
    data[0, 0, 0] = 0  # the range's minimum, so every ray's maximum (>= 50) shows
    vol = Volume(data)
    res = render(vol, RenderParams(*angles, mode="mip"))
    lit = res.image[..., 0] > 0
    rows, cols = np.nonzero(lit)
    h, w = lit.shape
    assert rows.min() <= EDGE_PX and cols.min() <= EDGE_PX, (rows.min(), cols.min())
    assert h - 1 - rows.max() <= EDGE_PX and w - 1 - cols.max() <= EDGE_PX, (h, w, rows.max(), cols.max())
    face = np.abs(View(*angles).matrix()) @ np.array(SHAPE[::-1], float)  # projected (x, y, z) sizes
    assert (cols.max() - cols.min() + 1, rows.max() - rows.min() + 1) == (round(face[0]), round(face[1]))
    assert lit.sum() == round(face[0]) * round(face[1])


def test_zoom_shrinks_the_work_and_the_picture():
    vol = _phantom()
    one = render(vol, RenderParams(20, 35, 0, mode="average"))
    two = render(vol, RenderParams(20, 35, 0, mode="average", zoom=2))
    r1, c1 = one.image.shape[:2]
    r2, c2 = two.image.shape[:2]
    # each size is ceil(span / zoom), plus at most one voxel of parity: within 2 of half
    assert abs(r2 - r1 / 2) <= 2 and abs(c2 - c1 / 2) <= 2
    # the warp samples exactly the voxels the permutation puts inside the zoomed box (an
    # independent count with renderer.view.permute), none of the cropped ones
    g = two.geometry
    nz, ny, nx = vol.shape
    q = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    s = permute(g, q)
    inside = int(((s[:, :2] >= 0) & (s[:, :2] < g.ns[:2])).all(1).sum())
    assert one.samples == q.shape[0] and two.samples == inside < one.samples
    assert two.visited < one.visited


def test_zoom_below_one_adds_border_and_loses_nothing():
    vol = _phantom()
    one = render(vol, RenderParams(20, 35, 0, mode="mip"))
    half = render(vol, RenderParams(20, 35, 0, mode="mip", zoom=0.5))
    # sizes ceil(2 span) vs ceil(span) + at most one voxel of parity
    assert half.image.shape[0] >= 2 * one.image.shape[0] - 4 and half.image.shape[1] >= 2 * one.image.shape[1] - 4
    assert half.samples == one.samples
    assert np.isclose(half.image.sum(), one.image.sum(), rtol=1e-6)


@pytest.mark.parametrize("kw, field", [({"zoom": 0.0}, "zoom"), ({"zoom": 100}, "zoom"), ({"zoom": float("nan")}, "zoom"),
                                       ({"fit": "cover"}, "fit")])
def test_bad_framing_names_the_field(kw, field):
    with pytest.raises(ValueError, match=f"^{field} must"):
        RenderParams(**kw)
    with pytest.raises(ValueError, match=f"^{field} must"):
        make_geometry(SHAPE, View(**kw))
