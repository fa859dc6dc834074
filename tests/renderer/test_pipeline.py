"""render(): only the stages a scene calls for run, and the record says which and why."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from renderer.params import RenderParams
from renderer.phantoms import sphere
from renderer.pipeline import render
from renderer.volume import Volume


@pytest.fixture()
def vol():
    return Volume(sphere(16)[0])


def statuses(res):
    return {s.name: s.status for s in res.stages}


def test_mip_runs_no_gradient_no_classification(vol):
    res = render(vol, RenderParams(10, 20, 30, mode="mip", shading=True))
    assert statuses(res) == {"setup": "ran", "gradient": "skipped", "classify": "skipped", "shade": "skipped",
                             "octree": "ran", "warp_composite": "ran", "finish": "ran"}
    assert "leaps" in res.stage("octree").why  # the scalar min-max leaves, no classification
    assert "mip" in res.stage("classify").why
    # nothing derived was stored but the TF-independent scalar min-max of the leaves and the
    # MIP leaves built on it: about 100 bytes per leaf of 8^3 voxels, nothing per voxel
    assert sorted(k[0] for k in vol.cache._d) == ["leafstats", "minmax-tree"]
    assert vol.cache.nbytes <= 128 * (vol.data.size / 8**3) + 4096


def test_composite_without_shading_computes_no_gradient(vol):
    res = render(vol, RenderParams(10, 20, 30, shading=False))
    assert statuses(res)["gradient"] == "skipped" and res.stage("gradient").why == "shading off"
    assert statuses(res)["classify"] == "ran"
    assert not any(k[0] == "gradient" for k in vol.cache._d)


def test_preclassified_volume_cached_per_transfer_function(vol):
    p = RenderParams(10, 20, 30, tf="grey")
    assert statuses(render(vol, p))["classify"] == "ran"
    assert statuses(render(vol, p.with_(rx=50)))["classify"] == "cached"  # the view changed, not the TF
    assert statuses(render(vol, p.with_(tf="mri_head")))["classify"] == "ran"


def test_shading_pre_reruns_per_frame_but_reuses_gradient(vol):
    p = RenderParams(10, 20, 30, shading=True)
    first, second = render(vol, p), render(vol, p.with_(ry=80))
    assert statuses(first)["gradient"] == "ran" and statuses(second)["gradient"] == "cached"
    assert statuses(second)["shade"] == "ran"  # the headlight moved with the view


def test_post_classification_classifies_per_sample(vol):
    res = render(vol, RenderParams(10, 20, 30, classification="post", shading=True))
    assert "per sample" in res.stage("classify").why and "per sample" in res.stage("shade").why
    assert not any(k[0] == "classified" for k in vol.cache._d)


def test_stage_times_and_counts_reported(vol):
    res = render(vol, RenderParams(10, 20, 30, octree="off"))
    assert res.samples == vol.data.size
    assert res.visited >= res.samples
    assert all(s.ms >= 0 for s in res.stages) and res.total_ms > 0
    assert res.stages_header().startswith("setup=ran, gradient=skipped, classify=ran")


@pytest.mark.parametrize(
    "field,value,match",
    [("mode", "xray", "mode must be one of composite, mip, minip, average"),
     ("filter", "cubic", "filter must be one of zoh, trilinear"),
     ("classification", "mid", "classification must be one of pre, post"),
     ("gradient", "prewitt", "gradient must be one of central, sobel"),
     ("tf", "nope", "tf must be one of"),
     ("ert", 0.0, r"ert .* must be in \(0, 1\]"),
     ("ert", 1.5, r"ert"),
     ("sampling", 9.0, r"sampling must be in \[0.25, 4\]"),
     ("ka", -0.1, r"ka must be in \[0, 1\]"),
     ("shininess", 0.0, r"shininess must be in \[1, 256\]")],
)
def test_invalid_parameters_name_the_field_and_range(field, value, match):
    with pytest.raises(ValueError, match=match):
        RenderParams(**{field: value})


def test_sampling_refines_the_grid_and_corrects_opacity(vol):
    """Twice the samples per mm, opacity corrected per step: each native ray agrees with the
    fine render at the same screen point (bilinear between fine rays) within 0.05 alpha at
    worst and 0.005 on average (discretisation of a smooth 16^3 sphere)."""
    from scipy.ndimage import map_coordinates

    p = RenderParams(10, 20, 30, tf="grey")
    native = render(vol, p)
    fine = render(vol, p.with_(sampling=2.0))
    assert render(vol, p.with_(sampling=2.0, octree="off")).samples == 8 * render(vol, p.with_(octree="off")).samples
    gn, gf = native.geometry, fine.geometry
    rows, cols = np.mgrid[0 : gn.image_shape[0], 0 : gn.image_shape[1]].astype(float)
    fr = (rows - gn.c_s[1]) * 2.0 + gf.c_s[1]
    fc = (cols - gn.c_s[0]) * 2.0 + gf.c_s[0]
    alpha_fine = map_coordinates(fine.image[..., 3], [fr, fc], order=1, mode="constant")
    diff = np.abs(native.image[..., 3] - alpha_fine)
    assert native.image[..., 3].max() > 0.3  # the sphere is really there
    assert diff.max() <= 0.05 and diff.mean() <= 0.005, (diff.max(), diff.mean())


def test_bricked_frames_reuse_every_bricks_preprocessing():
    """16 bricks keep their classified regions and octrees between views (bounded by bytes,
    not by entry count)."""
    from renderer import bricks

    vol = Volume(sphere(24)[0])
    p = RenderParams(20, -30, 10, tf="grey", octree="on")
    bricks.render_bricked(vol, p, 16)
    again = bricks.render_bricked(vol, p.with_(ry=40), 16)
    status = {s.name: s.status for s in again.stages}
    assert status["classify"] == "cached" and status["octree"] == "cached"


def test_cache_is_bounded_by_bytes():
    from renderer.volume import LRU

    c = LRU(maxbytes=1000)
    for i in range(10):
        c.put(i, np.zeros(100, np.uint8))
    assert len(c) == 10
    c.put("big", np.zeros(900, np.uint8))
    assert c.nbytes <= 1000 and c.get("big") is not None and c.get(0) is None


def test_cache_counts_an_object_under_two_keys_once():
    """The pipeline keeps its latest octree under a second key; that must not halve the cache."""
    from renderer.volume import LRU

    c = LRU(maxbytes=1000)
    a = np.zeros(600, np.uint8)
    c.put("tree", a)
    c.put("tree-last", a)
    assert c.nbytes == 600 and c.get("tree") is a and c.get("tree-last") is a
    c.put("other", np.zeros(300, np.uint8))  # 900 distinct bytes: nothing evicted
    assert len(c) == 3 and c.nbytes == 900
    c.put("more", np.zeros(200, np.uint8))  # 1100: the shared object's bytes go with its last key only
    assert c.get("tree") is None and c.get("tree-last") is None and len(c) == 2 and c.nbytes == 500


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 7), st.integers(0, 5)), min_size=1, max_size=40),
       st.integers(200, 3000))
def test_cache_bytes_kept_as_entries_come_and_go_equal_a_recount(ops, maxbytes):
    """The LRU keeps its byte count up to date per put and eviction; after any sequence of
    puts (keys replaced, one object under several keys) it equals the bytes of the distinct
    objects it holds, recounted, and stays in budget unless one entry alone is over it."""
    from renderer.volume import LRU

    objects = [np.zeros(100 * (j + 1), np.uint8) for j in range(6)]
    c = LRU(maxbytes=maxbytes)
    for key, j in ops:
        c.put(key, objects[j])
        held = {id(v): v.nbytes for v in c._d.values()}
        assert c.nbytes == sum(held.values())
        assert c.nbytes <= maxbytes or len(c) == 1


def test_cache_counts_an_object_that_grew_at_its_size_now():
    """An octree gains arrays after its first put (its shaded variants); putting it under
    another key counts it once, at its size then, and its bytes leave with its last key."""
    from renderer.volume import LRU

    class Tree:
        pass

    t = Tree()
    t.a = np.zeros(100, np.uint8)
    c = LRU(maxbytes=10_000)
    c.put("tree", t)
    assert c.nbytes == 100 + 64
    t.b = np.zeros(200, np.uint8)
    c.put("tree-last", t)
    assert c.nbytes == 300 + 64
    c.put("tree", np.zeros(10, np.uint8))
    c.put("tree-last", np.zeros(20, np.uint8))
    assert c.nbytes == 30


def test_finish_in_place_is_the_finish_into_a_new_image():
    """``finish(consume=True)`` turns a whole-image float32 subframe into the image in place
    (composite: clipped; projections: their grey picture written over the accumulators);
    a window inside the image gets a new one; the pictures are the same either way, and
    the same from the numpy backend."""
    from renderer import composite
    from renderer._kernels.raycast import MODE_AVERAGE, MODE_MINIP, MODE_MIP, MODE_OVER_PRE
    from renderer.warp import Subframe

    rng = np.random.default_rng(3)
    for mode, (r0, c0, rows, cols) in [(MODE_OVER_PRE, (0, 0, 7, 9)), (MODE_OVER_PRE, (1, 2, 5, 6)),
                                       (MODE_MIP, (0, 0, 7, 9)), (MODE_MIP, (1, 2, 5, 6)),
                                       (MODE_MINIP, (0, 0, 7, 9)), (MODE_AVERAGE, (0, 0, 7, 9))]:
        acc = (rng.random((rows, cols, 4)) * 1.4 - 0.2).astype(np.float32)
        make = lambda: Subframe(acc.copy(), np.zeros((rows, cols), np.int32), r0, c0, 0, 0)  # noqa: E731
        want = composite.finish(make(), (7, 9), mode, 0.0, 1.0)
        sub = make()
        got = composite.finish(sub, (7, 9), mode, 0.0, 1.0, consume=True)
        assert np.array_equal(got, want) and got.dtype == np.float32
        assert (got is sub.acc) == ((r0, c0, rows, cols) == (0, 0, 7, 9))
        ref = composite.finish(make(), (7, 9), mode, 0.0, 1.0, backend="numpy")
        assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))


@pytest.mark.parametrize("kw", [dict(tf="grey"), dict(tf="grey", shading=True, classification="post"),
                                dict(tf="grey", octree="off"), dict(mode="mip"), dict(mode="average")],
                         ids=["composite", "post-shaded", "no-octree", "mip", "average"])
def test_the_frame_rendered_into_its_image_is_the_window_rendered_then_finished(kw):
    """render() has the kernel clip as it stores and fill the image's rows itself (the
    window's rows at full width); finishing the window's subframe instead (clip, then copy
    into a zero image) gives the same bytes."""
    from renderer import composite
    from renderer.phantoms import shepp_logan
    from renderer.pipeline import prepare, render_plan

    vol = Volume(np.rint(shepp_logan(40) * 255).astype(np.uint8))
    params = RenderParams(30, 20, 10, fit="sphere", **kw)  # the image fits the bounding sphere
    got = render(vol, params).image
    plan = prepare(vol, params)
    sub = render_plan(plan)
    assert sub.shape != got.shape[:2]  # the window is smaller than the image here
    st = vol.stats
    want = composite.finish(sub, plan.geom.image_shape, plan.mode, st["vmin"], st["vmax"])
    assert np.array_equal(got, want)
