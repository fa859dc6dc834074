"""The warp's screen tiles (renderer/_kernels/tiles.py, renderer.warp.tile_ranges): every
screen voxel where a composite ray can take a sample in a leaf that is not empty lies inside
its tile's z range (brute force over every screen voxel of the window), the kernel equals its
numpy twin, and the images do not change while fewer screen voxels are visited."""

from __future__ import annotations

import numpy as np
import pytest

from renderer import bricks, octree, warp
from renderer.params import RenderParams
from renderer.phantoms import sphere
from renderer.pipeline import render
from renderer.transfer import ramp
from renderer.view import View, make_geometry
from renderer.volume import Volume
from server.volumes import builtin_head
from tests.renderer.tiles_off import without_tiles

VIEWS = [(0, 0, 0), (30, -20, 75), (90, 0, 0), (12, 171, -33), (45, 45, 45)]


def _tree(rng, nb, leaf, p_busy):
    flag = np.where(rng.random(nb) < p_busy, octree.LEAF_SAMPLE, octree.LEAF_EMPTY).astype(np.uint8)
    flag[tuple(rng.integers(0, n) for n in nb)] = octree.LEAF_HOMOGENEOUS  # busy too
    z = np.zeros(nb)
    return octree.Octree(flag, np.zeros(nb + (4,), np.float32), z, z, z, leaf, 0.0, ranges=False)


def _brute_force_misses(geom, lo, hi, start, shape_zyx, tree, tile_lo, tile_hi, window) -> int:
    """Screen voxels of the window whose exact virtual point lies in the owned box grown by
    the owner margin (where the warp's rays can own voxels: tests/renderer/test_view.py) and whose data point, clamped into the data
    as the sampler does, falls in a busy leaf, but outside its tile's z range."""
    r0, c0, rows, cols = window
    sy, sx, sz = np.meshgrid(np.arange(r0, r0 + rows), np.arange(c0, c0 + cols), np.arange(int(geom.ns[2])),
                             indexing="ij")
    s = np.stack([sx, sy, sz], axis=-1).reshape(-1, 3).astype(np.float64)
    q = s @ geom.virt_affine[:, :3].T + geom.virt_affine[:, 3]
    inside = ((q >= np.asarray(lo) - geom.own_margin) & (q <= np.asarray(hi) - 1 + geom.own_margin)).all(axis=1)
    p = (s - geom.o_s) @ geom.inv_affine[:, :3].T + geom.inv_affine[:, 3] - np.asarray(start, np.float64)
    n = np.array(shape_zyx[::-1])
    nb = np.array(tree.flag.shape[::-1])
    b = np.minimum(np.floor(np.clip(p, 0, n - 1)).astype(np.int64) >> tree.leaf_shift, nb - 1)
    busy = tree.flag[b[:, 2], b[:, 1], b[:, 0]] != octree.LEAF_EMPTY
    t = ((sy.reshape(-1) - r0) >> warp.TILE_SHIFT, (sx.reshape(-1) - c0) >> warp.TILE_SHIFT)
    z = sz.reshape(-1)
    out = (z < tile_lo[t]) | (z > tile_hi[t])
    return int((inside & busy & out).sum())


def _kernel_equals_twin(geom, lo, hi, tree, window):
    """The kernels and their twins: the frame to rounding, the tiles of one frame exactly."""
    from renderer._kernels import tiles, tiles_ref

    args = (geom.inv_affine, geom.virt_affine, geom.o_s.astype(float), np.zeros(3), np.asarray(lo, float),
            np.asarray(hi, float), float(geom.own_margin))
    a, b = tiles.frame(*args), tiles_ref.frame(*args)
    for x, y in zip(a, b):
        assert np.allclose(x, y, rtol=0, atol=1e-9 * (1 + np.abs(y).max()))
    out = []
    for kern in (tiles, tiles_ref):
        n = (-(-window[2] >> warp.TILE_SHIFT), -(-window[3] >> warp.TILE_SHIFT))
        t = np.full(n, tiles.NONE_LO, np.int32), np.full(n, tiles.NONE_HI, np.int32)
        kern.z_ranges(tree.shell, np.array(tree.flag.shape[::-1]), tree.leaf_shift, *a, window[0], window[1],
                      warp.TILE_SHIFT, *t)
        out.append(t)
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


@pytest.mark.parametrize("leaf", [4, 8])
@pytest.mark.parametrize("p_busy", [0.0, 0.03, 0.3, 1.0])
def test_every_busy_sample_lies_in_its_tiles_range(rng, leaf, p_busy):
    shape = (19, 23, 17)
    nb = tuple(-(-n // leaf) for n in shape)
    for view in VIEWS:
        tree = _tree(rng, nb, leaf, p_busy)
        geom = make_geometry(shape, View(*view), (1.0, 1.3, 0.9))
        lo, hi = np.zeros(3, np.int64), geom.nv.astype(np.int64)
        window = warp.screen_window(geom, lo, hi)
        tlo, thi = warp.tile_ranges(geom, lo, hi, (0, 0, 0), tree, window)
        _kernel_equals_twin(geom, lo, hi, tree, window)
        assert _brute_force_misses(geom, lo, hi, (0, 0, 0), shape, tree, tlo, thi, window) == 0, view
        if p_busy == 0.0:  # one busy leaf: most tiles hold no range at all
            assert 0 < (thi >= tlo).mean() < 0.5, view


@pytest.mark.nojit
def test_a_bricks_tiles_hold_its_busy_samples(rng):
    """The same for one brick of a 2 x 2 x 2 split: its own data region and owned box."""
    shape = (26, 21, 30)
    geom = make_geometry(shape, View(30, -20, 75))
    xs, ys, zs = ([0, int(n) // 2, int(n)] for n in geom.nv)
    lo, hi = np.array([xs[1], ys[0], zs[1]]), np.array([xs[2], ys[1], zs[2]])
    start, stop = bricks.data_region(geom, lo, hi)
    sub = tuple(int(b - a) for a, b in zip(start[::-1], stop[::-1]))
    tree = _tree(rng, tuple(-(-n // 4) for n in sub), 4, 0.2)
    window = warp.screen_window(geom, lo, hi)
    tlo, thi = warp.tile_ranges(geom, lo, hi, start, tree, window)
    assert _brute_force_misses(geom, lo, hi, start, sub, tree, tlo, thi, window) == 0


def test_tiles_cut_the_empty_space_around_an_object(rng):
    """A sphere in a large empty box: the tiles hold the sphere's rays to a short range and
    leave the tiles beside it empty."""
    shape = (48, 44, 40)
    nb = tuple(-(-n // 4) for n in shape)
    flag = np.full(nb, octree.LEAF_EMPTY, np.uint8)
    flag[4:8, 4:7, 5:8] = octree.LEAF_SAMPLE
    z = np.zeros(nb)
    tree = octree.Octree(flag, np.zeros(nb + (4,), np.float32), z, z, z, 4, 0.0, ranges=False)
    geom = make_geometry(shape, View(30, -20, 75))
    lo, hi = np.zeros(3, np.int64), geom.nv.astype(np.int64)
    window = warp.screen_window(geom, lo, hi)
    tlo, thi = warp.tile_ranges(geom, lo, hi, (0, 0, 0), tree, window)
    used = thi >= tlo
    assert 0 < used.mean() < 0.5
    assert (thi - tlo)[used].max() < 0.5 * geom.ns[2]


def _scenes():
    big = np.zeros((48, 44, 40), np.float32)
    big[2:18, 26:42, 22:38] = sphere(16)[0]
    tf = ramp(0.05, 1.0, 0.5, 0.0, 1.0)
    yield "corner", Volume(big), dict(tf=tf, ert=0.95)
    head = builtin_head()
    yield "head", Volume(head.data, spacing=head.spacing, name=head.name), dict(tf="mri_head", ert=0.95)


@pytest.mark.parametrize("kw", [{}, {"shading": True}, {"classification": "post"}, {"filter": "zoh"},
                                {"shading": True, "classification": "post"}], ids=str)
def test_tiles_change_no_image(monkeypatch, kw):
    for name, vol, base in _scenes():
        for view in VIEWS:
            p = RenderParams(*view, octree="on", **base, **kw)
            on = render(vol, p)
            with monkeypatch.context() as m:
                without_tiles(m)
                off = render(vol, p)
            assert np.array_equal(on.image, off.image), (name, view)
            assert on.samples == off.samples and on.visited <= off.visited, (name, view)
            if name == "corner":
                assert on.visited < off.visited, view


def test_bricked_frames_with_tiles_are_the_frames_without(monkeypatch):
    """Every brick's warp clips its rays to its own tiles: the merged frame is the one
    without tiles, bit for bit, and (early termination off, as bricks require) the one
    rendered whole to the bricks' stated 1e-6."""
    head = builtin_head()
    for view in ((90, 20, 0), (30, -20, 75)):
        for ert in (0.95, 1.0):
            p = RenderParams(*view, tf="mri_head", ert=ert, octree="on")
            split = bricks.render_bricked(head, p, 8)
            with monkeypatch.context() as m:
                without_tiles(m)
                plain = bricks.render_bricked(head, p, 8)
            assert np.array_equal(split.image, plain.image), (view, ert)
            if ert == 1.0:
                assert np.abs(render(head, p).image - split.image).max() <= 1e-6, view
