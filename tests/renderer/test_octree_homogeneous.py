"""Homogeneous octree leaves (renderer/octree.py, renderer.pipeline): a leaf of one value is
read as its constant, in runs over nodes of such leaves, in shaded frames where its normals
are flat, and it counts towards the tree paying under ``octree=auto``."""

from __future__ import annotations

import numpy as np
import pytest

from renderer import octree
from renderer.params import RenderParams
from renderer.phantoms import sphere
from renderer.pipeline import render
from renderer.transfer import ramp
from renderer.volume import Volume

TOL = 1e-6  # as tests/renderer/test_octree.py: the constant may differ from trilinear's in the last bit


def _runs_hold_one_constant(tree) -> int:
    """Check that every homogeneous leaf's run (its node at level ``leaf_node``) covers only
    leaves of its own constant; returns how many leaves' runs span more than the leaf."""
    spans = 0
    for z, y, x in zip(*np.nonzero(tree.flag == octree.LEAF_HOMOGENEOUS)):
        lvl = int(tree.leaf_node[z, y, x])
        if lvl == 0:
            continue
        spans += 1
        e = 1 << lvl
        sl = (slice((z >> lvl) * e, ((z >> lvl) + 1) * e), slice((y >> lvl) * e, ((y >> lvl) + 1) * e),
              slice((x >> lvl) * e, ((x >> lvl) + 1) * e))
        assert (tree.flag[sl] == octree.LEAF_HOMOGENEOUS).all()
        assert (tree.hconst[sl] == tree.hconst[z, y, x]).all(), (z, y, x, lvl)
    return spans


@pytest.mark.parametrize("kind", ["table", "classified", "post"])
def test_a_run_over_homogeneous_leaves_holds_one_constant(rng, kind, monkeypatch):
    """Neighbouring homogeneous leaves share a voxel plane of their read footprints, so a run
    over a node of homogeneous leaves (``leaf_node``) reads one constant: the kernel takes
    the first leaf's for the whole run.  Checked on blocks of several constant values, whose
    leaves meet leaves of other constants, in each path that makes homogeneous leaves."""
    data = rng.integers(0, 4, (5, 6, 7)).repeat(8, 0).repeat(8, 1).repeat(8, 2)[:37, :45, :51]  # 8^3 blocks
    data = (data * 50 + 20).astype(np.uint8)
    spans = 0
    for leaf_edge in (4, 8):
        stats = octree.leaf_stats(data[..., None], leaf=leaf_edge)
        if kind == "table":
            vtab = np.linspace(0.1, 1.0, 256)[:, None].repeat(4, 1)
            vtab[:, 0] = rng.random(256)
            args = dict(pre=True, vtab=vtab, vbase=0, stats=stats)
            src = data[..., None]
        elif kind == "classified":
            colours = rng.random((256, 4)).astype(np.float32) * 0.5 + 0.1
            src = colours[data]
            args = dict(pre=True, stats=octree.leaf_stats(src, leaf=leaf_edge))
        else:
            lut = np.linspace(0.0, 1.0, 256 * 4).reshape(256, 4).astype(np.float32)
            args = dict(pre=False, lut=lut, lut_lo=0.0, lut_scale=1.0, stats=stats)
            src = data[..., None].astype(np.float32)
        monkeypatch.setattr(octree, "leaf_size", lambda *a, **k: leaf_edge)
        tree = octree.build(src, 0.0, **args)
        spans += _runs_hold_one_constant(tree)
    assert spans > 0  # runs over several leaves happen


@pytest.mark.parametrize("packed", [False, True], ids=["codes", "packed"])
def test_flat_leaves_follow_their_definition(rng, packed):
    """Leaves whose read footprint holds the vanishing gradient's code only (direction codes
    or packed gradients), both backends."""
    from renderer._kernels.normals import FLAT, PACK_FLAT

    flat = PACK_FLAT if packed else FLAT
    codes = np.full((19, 22, 13), flat, np.uint32 if packed else np.uint16)
    codes[rng.random(codes.shape) < 0.01] = 7
    nb = (5, 6, 4)
    want = np.array([[[(codes[z * 4:z * 4 + 5, y * 4:y * 4 + 5, x * 4:x * 4 + 5] == flat).all() for x in range(nb[2])]
                      for y in range(nb[1])] for z in range(nb[0])])
    assert want.any() and not want.all()
    for backend in ("numba", "numpy"):
        assert np.array_equal(octree.flat_leaves(codes, flat, nb, 4, backend), want), backend


@pytest.mark.parametrize("kind", [dict(classification="pre"), dict(classification="post"),
                                  dict(classification="post", normals="exact")], ids=["pre", "post", "post-exact"])
@pytest.mark.parametrize("angles", [(0, 0, 0), (30, -20, 75)])
def test_shaded_homogeneous_leaves_are_read_as_constants_where_that_is_exact(kind, angles):
    """Shaded frames keep a homogeneous leaf's shortcut only where its constant is what the
    samples would be: quantised normals all flat in its footprint (every corner shades to
    ka + kd, no highlight), or post-classification with exact gradients (the constant holds
    the gradient).  Blocks of constant values: leaves inside a block are flat, leaves at its
    faces are homogeneous but not flat (their normals see the next block).  The tree's frame
    is the frame without it, and it does read constants."""
    data = (np.indices((5, 5, 5)).sum(axis=0) % 3 * 60 + 40).repeat(12, 0).repeat(12, 1).repeat(12, 2)
    vol = Volume(data.astype(np.uint8))
    dense = ramp(0.0, 255.0, 0.05, 0.0, 255.0)  # every value visible: little to skip but the constants
    p = RenderParams(*angles, tf=dense, shading=True, **kind)
    off = render(vol, p.with_(octree="off"))
    on = render(vol, p.with_(octree="on"))
    assert np.abs(on.image - off.image).max() <= TOL
    assert "homogeneous" in on.stage("octree").why
    auto = render(vol, p)  # the constants make the tree pay
    assert auto.info["octree_used"] and np.array_equal(auto.image, on.image)


def test_dense_tf_turns_the_octree_off_in_auto_mode_unless_leaves_are_constant():
    """``octree=auto`` under a TF that makes every value visible: with noise on every voxel
    no leaf can be skipped or taken as a constant, and the tree is not used; on the plain
    sphere (constant inside and outside) the homogeneous leaves pay in an unshaded frame,
    which reads their constant, and not in a shaded one, which samples them."""
    data = sphere(32)[0]
    noisy = Volume((data + np.random.default_rng(5).uniform(0.0, 0.01, data.shape)).astype(np.float32))
    dense = ramp(-1.0, 0.0, 0.5, 0.0, 1.0)  # every value opaque: nothing to skip
    res = render(noisy, RenderParams(10, 20, 30, tf=dense))
    assert not res.info["octree_used"] and res.stage("octree").status == "skipped"
    assert "cannot pay" in res.stage("octree").why
    vol = Volume(data)
    constant = render(vol, RenderParams(10, 20, 30, tf=dense))
    assert constant.info["octree_used"] and "homogeneous" in constant.stage("octree").why
    off = render(vol, RenderParams(10, 20, 30, tf=dense, octree="off"))
    assert np.abs(constant.image - off.image).max() <= 1e-6
    shaded = render(vol, RenderParams(10, 20, 30, tf=dense, shading=True))
    assert not shaded.info["octree_used"] and "cannot pay" in shaded.stage("octree").why
    sparse = render(vol, RenderParams(10, 20, 30, tf="grey"))
    assert sparse.info["octree_used"] and "used" in sparse.stage("octree").why
