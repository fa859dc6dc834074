"""Octree empty-space skipping (renderer/octree.py): exact at threshold 0, cached per TF,
not used where it cannot pay, and a real speed-up mechanism (screen voxels leapt)."""

from __future__ import annotations

import numpy as np
import pytest

from renderer import octree
from renderer._kernels import octree as okern, octree_ref
from renderer.params import RenderParams, resolve_tf
from renderer.phantoms import shepp_logan, sphere
from renderer.pipeline import render
from renderer.transfer import TransferFunction, ramp
from renderer.volume import Volume
from server.volumes import builtin_head

# Threshold 0: skipping is bit-identical; the homogeneous-leaf constant may differ from
# trilinear's c(1-f) + cf in the last bit, so the stated tolerance is 1e-6.
TOL = 1e-6


@pytest.fixture(scope="module")
def head():
    return builtin_head()


@pytest.fixture(params=[octree.SMALL_LEAF, octree.LEAF], ids=lambda e: f"leaf{e}")
def leaf(request, monkeypatch):
    """Both leaf edges: the small volumes' (the default for every volume here) and the large
    ones' (forced by making no volume small)."""
    if request.param == octree.LEAF:
        monkeypatch.setattr(octree, "SMALL_VOXELS", 0)
    return request.param


@pytest.fixture
def no_tiles(monkeypatch):
    """The warp without its per-tile z ranges (renderer._kernels.tiles), for the tests of
    the leaps and clips it would otherwise make redundant in their scenes."""
    from tests.renderer.tiles_off import without_tiles

    without_tiles(monkeypatch)


def _fresh(vol):
    """A copy without the original's caches (the trees of the other leaf edge)."""
    return Volume(vol.data, spacing=vol.spacing, name=vol.name)


SCENES = [dict(classification=c, shading=s, filter=f) for c in ("pre", "post") for s in (False, True) for f in ("zoh", "trilinear")]


@pytest.mark.parametrize("scene", SCENES, ids=lambda d: "-".join(str(v) for v in d.values()))
@pytest.mark.parametrize("angles", [(0, 0, 0), (30, -20, 75), (100, -135, 170)])
def test_threshold_zero_equals_no_octree_on_phantoms(scene, angles, leaf):
    vol = Volume(shepp_logan(40))
    assert octree.leaf_size(vol.data.shape[:3]) == leaf
    p = RenderParams(*angles, tf="grey", **scene)
    off = render(vol, p.with_(octree="off"))
    on = render(vol, p.with_(octree="on"))
    assert on.info["octree_used"] and on.info["leapt"] > 0
    assert np.abs(on.image - off.image).max() <= TOL


@pytest.mark.parametrize("classification", ["pre", "post"])
def test_threshold_zero_equals_no_octree_on_the_real_head(head, classification, leaf):
    head = _fresh(head)
    assert octree.leaf_size(head.data.shape[:3]) == leaf
    p = RenderParams(20, -30, 10, tf="mri_head", shading=True, classification=classification)
    off = render(head, p.with_(octree="off"))
    on = render(head, p.with_(octree="on"))
    assert on.info["octree_used"]
    assert on.info["leapt"] > 0.2 * off.visited  # the head has real empty space to skip
    assert np.abs(on.image - off.image).max() <= TOL


def test_threshold_trades_error_for_fewer_samples(head):
    p = RenderParams(20, -30, 10, tf="mri_head", octree="on")
    exact = render(head, p.with_(octree="off"))
    prev_err, prev_samples = -1.0, exact.samples + 1
    for t in (0, 5, 50):
        res = render(head, p.with_(octree_threshold=t))
        err = float(np.sqrt(np.mean((res.image - exact.image) ** 2)))
        assert err >= prev_err - 1e-9 and res.samples <= prev_samples
        prev_err, prev_samples = err, res.samples
    assert prev_err > 0.0  # threshold 50 really drops material


def test_octree_cached_per_tf_and_rebuilt_on_change():
    vol = Volume(sphere(32)[0])
    p = RenderParams(10, 20, 30, tf="grey", octree="on")
    assert render(vol, p).stage("octree").status == "ran"
    assert render(vol, p.with_(rx=70)).stage("octree").status == "cached"
    assert render(vol, p.with_(tf="mri_head")).stage("octree").status == "ran"
    assert "built in" in render(vol, p).stage("octree").why


_STRUCTURE = ("flag", "pyr_off", "pyr_dims", "leaf_node", "leaf_dist", "leaf_box", "shell")
_VALUES = ("hconst", "leaf_min", "leaf_max", "leaf_alpha_max")


def _same_tree(a, b):
    for name in _STRUCTURE + _VALUES:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.empty_fraction == b.empty_fraction and a.threshold == b.threshold


def test_a_tf_edit_that_keeps_the_flags_reuses_the_structure(rng, leaf):
    """A tree built ``like`` one of another TF: where the flags come out the same it shares
    that tree's structure, else it is built anew; either way every field is what a build
    from nothing gives (its shortcut-free twin too)."""
    data = rng.integers(0, 30, (27, 34, 21)).astype(np.uint8)  # transparent values ...
    data[10:, 12:, 8:] = rng.integers(30, 200, (17, 22, 13))  # ... around a block of visible ones
    data[:9, :9, :9] = 150  # homogeneous leaves
    data4 = data[..., None]
    vtab = rng.random((200, 4))
    vtab[:30, 3] = 0.0
    vtab[150, 3] = 0.5
    stats = octree.leaf_stats(data4, leaf=leaf)
    first = octree.build(data4, 0.0, True, vtab=vtab, vbase=0, stats=stats)
    octree.without_shortcut(first)  # the shaded frames' twin exists on the earlier tree
    assert first.empty_fraction > 0 and (first.flag == octree.LEAF_HOMOGENEOUS).any()
    edit = vtab.copy()
    edit[:, :3] = rng.random((200, 3))  # new colours ...
    edit[:, 3] *= 0.5  # ... and opacities: the same values stay transparent
    reveal = edit.copy()
    reveal[vtab[:, 3] == 0.0, 3] = 0.25  # every transparent value made visible
    for tab, shared in ((edit, True), (reveal, False)):
        got = octree.build(data4, 0.0, True, vtab=tab, vbase=0, stats=stats, like=first)
        want = octree.build(data4, 0.0, True, vtab=tab, vbase=0, stats=stats)
        assert (got.leaf_dist is first.leaf_dist) == shared == got.reused
        _same_tree(got, want)
        _same_tree(octree.without_shortcut(got), octree.without_shortcut(want))
        assert not np.array_equal(got.hconst, first.hconst)


@pytest.mark.parametrize("scene", ["head", "phantom"])
def test_a_tf_edit_that_keeps_the_flags_renders_as_a_fresh_volume(head, scene):
    """Through the pipeline: the edited TF's frame after a frame of the first TF (a tree
    reused) is the same image as on a volume that never saw the first TF.  The uint8
    phantom has homogeneous leaves, whose constants the edit changes."""
    vol0 = head if scene == "head" else Volume(np.rint(255 * shepp_logan(48)).astype(np.uint8))
    base = resolve_tf(vol0, "mri_head") if scene == "head" else ramp(12.75, 255.0, 0.4, 0.0, 255.0)
    edit = TransferFunction(tuple((v, g, r, b, 0.7 * a) for v, r, g, b, a in base.points), name="edited")
    for shading in (False, True):
        p = RenderParams(90, 20, 0, tf=base, octree="on", shading=shading)
        vol = _fresh(vol0)
        render(vol, p)
        got = render(vol, p.with_(tf=edit))
        want = render(_fresh(vol0), p.with_(tf=edit))
        assert got.stage("octree").status == "ran" and "previous TF" in got.stage("octree").why
        assert np.array_equal(got.image, want.image)


@pytest.mark.parametrize("mode", ["mip", "minip"])
@pytest.mark.parametrize("filt", ["zoh", "trilinear"])
@pytest.mark.parametrize("angles", [(0, 0, 0), (30, -20, 75), (100, -135, 170)])
def test_mip_leaps_change_nothing(head, mode, filt, angles):
    """MIP / MinIP leap over leaves whose scalar max (min) cannot change the ray's running
    value: the image is the one without leaps, exactly (same samples where it matters)."""
    p = RenderParams(*angles, mode=mode, filter=filt)
    off = render(head, p.with_(octree="off"))
    on = render(head, p)
    assert on.info["octree_used"] and on.info["leapt"] > 0
    assert on.samples < off.samples
    assert np.array_equal(on.image, off.image)


@pytest.mark.parametrize("mode", ["mip", "minip"])
@pytest.mark.parametrize("angles", [(0, 0, 0), (30, -20, 75), (100, -135, 170), (91, 44, -13)])
def test_mip_seeded_from_the_neighbour_changes_nothing(rng, mode, angles):
    """A MIP / MinIP ray starts from its own sample at its left neighbour's extreme depth.
    On noise with a bright and a dark blob (extremes at every depth, neighbours disagree)
    the image and the first owned depths are those of the exhaustive walk, bit for bit."""
    data = rng.normal(100.0, 20.0, size=(30, 34, 38)).astype(np.float32)
    z, y, x = np.mgrid[:30, :34, :38]
    data[(z - 20) ** 2 + (y - 10) ** 2 + (x - 25) ** 2 < 40] += 120.0
    data[(z - 8) ** 2 + (y - 22) ** 2 + (x - 12) ** 2 < 30] -= 90.0
    vol = Volume(data)
    p = RenderParams(*angles, mode=mode)
    off = render(vol, p.with_(octree="off"))
    on = render(vol, p.with_(octree="on"))
    assert on.info["octree_used"] and on.info["leapt"] > 0
    assert np.array_equal(on.image, off.image)


def test_average_never_leaps():
    vol = Volume(sphere(16)[0])
    res = render(vol, RenderParams(mode="average", octree="on"))
    assert res.stage("octree").status == "skipped" and not res.info["octree_used"]


@pytest.mark.nojit
def test_leaf_minmax_kernel_equals_numpy(rng):
    data = rng.normal(size=(9, 17, 12, 2)).astype(np.float32)
    for bsize in (2, 4, 8):
        nb = [-(-n // bsize) for n in data.shape[:3]]
        a = np.empty((*nb, 2)), np.empty((*nb, 2))
        b = np.empty((*nb, 2)), np.empty((*nb, 2))
        okern.leaf_minmax(data, bsize, *a)
        octree_ref.leaf_minmax(data, bsize, *b)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        # leaf (0,0,0) covers voxels 0..bsize inclusive
        assert a[1][0, 0, 0, 0] == data[: bsize + 1, : bsize + 1, : bsize + 1, 0].max()


def test_bad_threshold_names_the_field():
    with pytest.raises(ValueError, match=r"octree_threshold must be in \[0, 255\]"):
        RenderParams(octree_threshold=300)
    with pytest.raises(ValueError, match="octree must be one of auto, on, off"):
        RenderParams(octree="maybe")
    with pytest.raises(ValueError, match="octree_threshold"):
        octree.build(np.zeros((2, 2, 2, 4), np.float32), -1.0, True)


def test_leaf_edge_is_4_up_to_the_small_volume_size_then_8():
    assert octree.leaf_size((160, 160, 160)) == 4  # 4.1 M voxels <= 4 Mi
    assert octree.leaf_size((162, 162, 162)) == 8  # 4.25 M voxels
    assert octree.leaf_size((250, 512, 512)) == 8
    assert octree.leaf_size((84, 128, 128), composite=False) == 8  # MIP / MinIP: always 8
    data = np.zeros((9, 9, 9, 1))
    tree = octree.build(data, 0.0, True, vtab=np.zeros((1, 4)), vbase=0)
    assert tree.leaf_size == 4 and tree.flag.shape == (3, 3, 3)  # ceil(9 / 4)
    mins, maxs = octree.leaf_stats(data, leaf=8)
    assert mins.shape == (2, 2, 2, 1) and octree.minmax((mins, maxs), (9, 9, 9)).leaf_size == 8
    with pytest.raises(ValueError, match="do not cover"):
        octree.minmax((mins, maxs), (17, 9, 9))
    with pytest.raises(ValueError, match="do not cover"):
        octree.build(data, 0.0, True, vtab=np.zeros((1, 4)), vbase=0, stats=(mins, maxs))


@pytest.mark.parametrize("n", [1, 2, 3, 8, 203, 1000])
def test_range_max_is_the_maximum_over_the_range(rng, n):
    v = rng.random(n).astype(np.float32)
    i0 = rng.integers(0, n, 3000)
    i1 = np.minimum(n - 1, i0 + rng.integers(0, n, 3000))
    i0[:2], i1[:2] = (0, n - 1), (n - 1, n - 1)  # the whole range and the last value alone
    want = np.array([v[a:b + 1].max() for a, b in zip(i0, i1)], np.float64)
    assert np.array_equal(octree_ref.range_max(octree_ref.range_max_table(v), octree_ref.log2_table(n), i0, i1), want)


@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 5, 7), (11, 16, 33)])
def test_pyramid_nodes_hold_their_leaves_range(rng, shape):
    mins = rng.random(shape)
    maxs = mins + rng.random(shape)
    t = octree.Octree(np.zeros(shape, np.uint8), np.zeros(shape + (4,), np.float32), mins, maxs, maxs, 4, 0.0)
    for lvl, (off, dims) in enumerate(zip(t.pyr_off, t.pyr_dims)):
        e = 1 << lvl
        for z, y, x in [(0, 0, 0), tuple(d - 1 for d in dims), tuple(d // 2 for d in dims)]:
            k = off + (z * dims[1] + y) * dims[2] + x
            block = np.s_[z * e:(z + 1) * e, y * e:(y + 1) * e, x * e:(x + 1) * e]
            assert t.pyr_min[k] == mins[block].min() and t.pyr_max[k] == maxs[block].max()


def _brute_leaf_node(flag: np.ndarray) -> np.ndarray:
    """leaf_node by definition: per leaf, over the aligned nodes of 2**l leaves that hold it,
    the largest level whose leaves (inside the grid) are all empty, else all sampled, else
    all homogeneous."""
    out = np.zeros(flag.shape, np.int8)
    top = (max(flag.shape) - 1).bit_length() + 1  # the levels up to the single root node
    for z, y, x in np.ndindex(*flag.shape):
        empty = busy = -1
        for lvl in range(top):
            e = 1 << lvl
            block = flag[(z >> lvl) * e:((z >> lvl) + 1) * e, (y >> lvl) * e:((y >> lvl) + 1) * e,
                         (x >> lvl) * e:((x >> lvl) + 1) * e]
            if (block == octree.LEAF_EMPTY).all():
                empty = lvl
            if (block == octree.LEAF_SAMPLE).all() or (block == octree.LEAF_HOMOGENEOUS).all():
                busy = lvl
        out[z, y, x] = -1 - empty if empty >= 0 else max(busy, 0)
    return out


@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 5, 7), (9, 16, 12)])
@pytest.mark.parametrize("p_empty", [0.0, 0.5, 0.9, 1.0])
@pytest.mark.parametrize("p_homogeneous", [0.2, 0.9])
def test_leaf_node_levels_match_their_definition(rng, shape, p_empty, p_homogeneous):
    flag = np.where(rng.random(shape) < p_empty, octree.LEAF_EMPTY,
                    np.where(rng.random(shape) < p_homogeneous, octree.LEAF_HOMOGENEOUS,
                             octree.LEAF_SAMPLE)).astype(np.uint8)
    flag[: shape[0] // 2, : shape[1] // 2] = octree.LEAF_EMPTY  # a block of empty space to leap over
    block = shape[0] >= 8
    if block:  # an aligned node of 2^3 leaves, all homogeneous
        flag[6:8, 0:2, 0:2] = octree.LEAF_HOMOGENEOUS
    z = np.zeros(shape)
    want = _brute_leaf_node(flag)
    for ranges in (True, False):
        for backend in ("numba", "numpy"):
            t = octree.Octree(flag, np.zeros(shape + (4,), np.float32), z, z, z, 4, 0.0, ranges=ranges, backend=backend)
            assert np.array_equal(t.leaf_node, want), backend
    if block:
        assert (want[6:8, 0:2, 0:2] >= 1).all()  # a run goes over the node's leaves


@pytest.mark.nojit
@pytest.mark.parametrize("dtype", [np.uint8, np.int16])
def test_table_leaves_follow_their_definition(rng, dtype):
    """The flags of integer scalars classified through a value table, both backends, against
    the definition per leaf: the largest table alpha over the leaf's [min, max] values."""
    lo = 0 if dtype == np.uint8 else -300
    data = rng.integers(lo, lo + 200, (13, 18, 11)).astype(dtype)
    data[:6, :6, :6] = lo + 7  # homogeneous leaves
    data4 = data[..., None]
    vbase = int(data.min())
    vtab = rng.random((int(data.max()) - vbase + 1, 4))
    vtab[rng.random(len(vtab)) < 0.6, 3] = 0.0  # many transparent values
    vtab[lo + 7 - vbase, 3] = 0.9  # the homogeneous leaves are not empty
    mins, maxs = octree.leaf_stats(data4, leaf=4)
    for threshold in (0.0, 60.0):
        a, b = (octree.build(data4, threshold, True, vtab=vtab, vbase=vbase, stats=(mins, maxs), backend=be)
                for be in ("numba", "numpy"))
        i0, i1 = mins[..., 0].astype(int) - vbase, maxs[..., 0].astype(int) - vbase
        want = np.array([vtab[p:q + 1, 3].max() for p, q in zip(i0.ravel(), i1.ravel())]).reshape(i0.shape)
        flag = np.where(want <= threshold / 255.0, octree.LEAF_EMPTY,
                        np.where(i0 == i1, octree.LEAF_HOMOGENEOUS, octree.LEAF_SAMPLE))
        for t in (a, b):
            assert np.array_equal(t.leaf_alpha_max, want) and np.array_equal(t.flag, flag)
            assert np.array_equal(t.hconst, vtab[i0].astype(np.float32))
            assert np.array_equal(t.leaf_node, _brute_leaf_node(flag))
        assert (a.flag == octree.LEAF_HOMOGENEOUS).any() and (a.flag == octree.LEAF_SAMPLE).any()


def test_composite_trees_skip_the_ranges_that_only_mip_reads(head):
    """A composite tree has no per-node scalar ranges (a TF change need not build them);
    the warp refuses it for MIP rather than read placeholders."""
    from renderer import warp
    from renderer._kernels import raycast
    from renderer.view import make_geometry

    data4 = head.data[..., None]
    tree = octree.build(data4, 0.0, False, lut=np.ones((4, 4), np.float32), lut_lo=0.0, lut_scale=1.0)
    assert not tree.ranges and tree.pyr_max.size == 1
    geom = make_geometry(head.shape, RenderParams().view, head.spacing)
    with pytest.raises(ValueError, match="scalar ranges"):
        warp.warp_composite(data4, geom, raycast.MODE_MIP, raycast.FILTER_TRILINEAR, tree=tree)
    mins, maxs = octree.leaf_stats(data4, leaf=octree.leaf_size(data4.shape[:3], composite=False))
    assert octree.minmax((mins, maxs), data4.shape[:3]).ranges


@pytest.mark.parametrize("shape", [(1, 1, 1), (4, 6, 5), (9, 16, 12)])
@pytest.mark.parametrize("p_empty", [0.5, 0.95, 1.0])
def test_empty_distance_is_the_chebyshev_distance_to_a_non_empty_leaf(rng, shape, p_empty):
    empty = rng.random(shape) < p_empty
    empty[: shape[0] // 2 + 1, : shape[1] // 2 + 1] = True  # room for long leaps
    got = octree._empty_distance(empty)
    full = np.argwhere(~empty)
    for idx in np.ndindex(*shape):
        if not empty[idx]:
            assert got[idx] == 0
        elif len(full) == 0:
            assert got[idx] == 127
        else:
            assert got[idx] == np.abs(full - np.array(idx)).max(axis=1).min()


def test_distance_leaps_change_nothing_and_leap_farther(leaf, monkeypatch, no_tiles):
    """A sphere in a large empty box: the leaps out of the cube of empty leaves skip only
    empty space (the image is the one without the octree, and the one with the node leaps
    alone) and, on the large volumes' leaves, visit fewer screen voxels than those (without
    the screen tiles, which cut the rays to the sphere's surroundings first)."""
    big = np.zeros((40, 44, 48), np.float32)
    big[12:28, 14:30, 16:32] = sphere(16)[0]
    p = RenderParams(30, -20, 75, tf="grey", octree="on")
    on = render(Volume(big), p)
    off = render(Volume(big), p.with_(octree="off"))
    monkeypatch.setattr(octree, "_empty_distance", lambda empty: np.zeros(empty.shape, np.int8))
    nodes = render(Volume(big), p)
    assert np.abs(on.image - off.image).max() <= TOL
    assert np.array_equal(on.image, nodes.image)
    if leaf == octree.LEAF:
        assert on.visited < nodes.visited
    else:
        assert on.visited == nodes.visited  # small volumes' trees have no distances


def test_busy_box_is_the_brute_force_bounding_box():
    rng = np.random.default_rng(7)
    for trial in range(40):
        busy = rng.random(tuple(rng.integers(1, 9, 3))) < rng.choice([0.0, 0.02, 0.2, 1.0])
        got = octree._busy_box(busy)
        z, y, x = np.nonzero(busy)
        want = [0, -1, 0, -1, 0, -1] if busy.sum() == 0 else [x.min(), x.max(), y.min(), y.max(), z.min(), z.max()]
        assert got.tolist() == want, busy.shape


@pytest.mark.parametrize("where", ["corner", "centre", "none"])
def test_rays_clipped_to_the_busy_box_change_nothing(leaf, monkeypatch, where, no_tiles):
    """An object in one corner of a large empty volume (or in its centre, or nothing at
    all): clipping the rays to the box of non-empty leaves skips only empty space (the image
    is the one without the octree, and the one with the box as large as the grid) and
    visits fewer screen voxels (without the screen tiles, which clip tighter)."""
    big = np.zeros((48, 44, 40), np.float32)
    if where == "corner":
        big[2:18, 26:42, 22:38] = sphere(16)[0]
    elif where == "centre":
        big[16:32, 14:30, 12:28] = sphere(16)[0]
    for view in ((30, -20, 75), (0, 0, 0), (90, 0, 0), (12, 171, -33)):
        p = RenderParams(*view, tf=ramp(0.05, 1.0, 0.5, 0.0, 1.0), octree="on", ert=0.95)  # 0 is empty
        on = render(Volume(big), p)
        off = render(Volume(big), p.with_(octree="off"))
        with monkeypatch.context() as m:
            m.setattr(octree, "_busy_box", lambda busy: np.array([0, busy.shape[2] - 1, 0, busy.shape[1] - 1,
                                                                   0, busy.shape[0] - 1], np.int64))
            whole = render(Volume(big), p)
        assert np.abs(on.image - off.image).max() <= TOL, view
        assert np.array_equal(on.image, whole.image), view
        assert on.samples == whole.samples, view
        assert on.visited < whole.visited, view  # every box here is smaller than the grid


@pytest.mark.nojit
def test_shell_is_the_busy_leaves_with_an_empty_or_outside_face(rng):
    for shape in [(1, 1, 1), (2, 5, 3), (6, 7, 9)]:
        for p_empty in (0.0, 0.3, 0.9):
            flag = np.where(rng.random(shape) < p_empty, octree.LEAF_EMPTY, octree.LEAF_SAMPLE).astype(np.uint8)
            z = np.zeros(shape)
            want = []
            pad = np.pad(flag != octree.LEAF_EMPTY, 1)  # outside the grid counts as empty
            for i, j, k in np.ndindex(*shape):
                if pad[i + 1, j + 1, k + 1] and not all(pad[i + 1 + d[0], j + 1 + d[1], k + 1 + d[2]] for d in
                                                        ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1),
                                                         (0, 0, -1))):
                    want.append([k, j, i])
            for backend in ("numba", "numpy"):
                t = octree.Octree(flag, np.zeros(shape + (4,), np.float32), z, z, z, 4, 0.0, ranges=False,
                                  backend=backend)
                assert t.shell.tolist() == want, (shape, p_empty, backend)
