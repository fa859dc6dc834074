"""Transfer-function presets per modality, window/level, custom control points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from renderer.params import PARAM_CHOICES, RenderParams
from renderer.pipeline import render
from renderer.transfer import (
    CT_WINDOWS,
    PRESETS,
    TransferFunction,
    custom,
    preset,
    presets_for,
    ramp,
    window_ramp,
)
from renderer.volume import Volume

CT_PRESETS = ("ct_bone", "ct_soft_tissue", "ct_lung")
MRI_PRESETS = ("mri_head", "mri_brain")
PCT = ("p50", "p75", "p90", "p98", "p99")


def alpha(tf, v):
    return float(tf(np.array([v], dtype=np.float64))[0, 3])


def pdict(vals):
    return dict(zip(PCT, vals))


# ---- registry


def test_presets_registry():
    assert isinstance(PRESETS, tuple) and PRESETS[:3] == ("grey", "mri_head", "mip_like")
    for name in (*CT_PRESETS, *MRI_PRESETS, "generic"):
        assert name in PRESETS
    assert len(set(PRESETS)) == len(PRESETS)
    assert PARAM_CHOICES["tf"] == PRESETS
    for name in PRESETS:
        assert RenderParams(tf=name).tf == name


def test_presets_for_modality():
    assert presets_for("CT")[:3] == CT_PRESETS
    assert presets_for("ct") == presets_for("CT")
    assert presets_for("MRI")[:2] == MRI_PRESETS == presets_for("MR")[:2] == presets_for("mri")[:2]
    for m in ("unknown", None, "", "phantom", "PT"):
        assert presets_for(m)[0] == "generic"
        assert not set(presets_for(m)) & set(CT_PRESETS + MRI_PRESETS)
    assert not set(presets_for("CT")) & set(MRI_PRESETS)
    assert not set(presets_for("MRI")) & set(CT_PRESETS)
    offered = set()
    for m in ("CT", "MRI", "unknown"):
        assert set(presets_for(m)) <= set(PRESETS) and "grey" in presets_for(m)
        offered |= set(presets_for(m))
    assert offered == set(PRESETS)


# ---- every preset is a valid map for any range and percentiles


@settings(max_examples=60, deadline=None)
@given(
    vmin=st.floats(-5000, 5000),
    span=st.floats(1e-3, 1e5),
    fracs=st.lists(st.floats(0, 1), min_size=5, max_size=5),
)
def test_every_preset_valid(vmin, span, fracs):
    vmax = vmin + span
    p = pdict(sorted(vmin + f * span for f in fracs))
    for name in PRESETS:
        tf = preset(name, vmin, vmax, p)
        assert isinstance(tf, TransferFunction) and tf.name == name
        lut, lo, scale = tf.table(vmin, vmax, size=64)
        assert lut.shape == (64, 4) and np.isfinite(lut).all()
        assert (lut >= 0).all() and (lut <= 1).all()


def test_degenerate_percentiles():
    for name in PRESETS:
        tf = preset(name, 0.0, 0.0, pdict([0.0] * 5))  # a constant volume
        assert np.isfinite(tf(np.array([0.0]))).all()
    # a binary mask: more than a quarter of the voxels at the maximum
    for name in ("grey", "mip_like", "generic", "mri_head"):
        tf = preset(name, 0.0, 1.0, pdict([0.0, 1.0, 1.0, 1.0, 1.0]))
        assert alpha(tf, 1.0) > 0.2 and alpha(tf, 0.0) == 0.0, name


def test_unknown_preset():
    with pytest.raises(KeyError):
        preset("nope", 0, 1, pdict([0.5] * 5))


# ---- CT presets are in Hounsfield units


def ct(name, vmin=-1024.0, vmax=3071.0):
    return preset(name, vmin, vmax, pdict([-900, -100, 40, 400, 1000]))


def test_ct_presets_fixed_in_hu():
    for name in CT_PRESETS:
        a = ct(name)
        b = preset(name, -2000.0, 100.0, pdict([-1500, -1000, -500, 0, 50]))
        assert a.points == b.points  # not placed by the data's range or percentiles
        assert alpha(a, -1000) == 0.0  # air is transparent in every CT preset


def test_ct_bone():
    tf = ct("ct_bone")
    assert alpha(tf, 0) == alpha(tf, 60) == alpha(tf, -100) == 0.0  # water, soft tissue, fat
    assert alpha(tf, 300) > 0.1
    assert alpha(tf, 1000) > 0.5 and alpha(tf, 1000) > alpha(tf, 300)


def test_ct_soft_tissue():
    tf = ct("ct_soft_tissue")
    assert alpha(tf, -800) == 0.0
    assert 0.0 < alpha(tf, -300) <= alpha(tf, 40) < alpha(tf, 1000)  # skin surface, muscle, bone
    r, g, b, _ = tf(np.array([40.0]))[0]
    assert r > g and r > b  # soft tissue reddish


def test_ct_lung():
    tf = ct("ct_lung")
    assert alpha(tf, -990) == 0.0  # air in the airways
    assert alpha(tf, -800) > 0.0 and alpha(tf, -450) > 0.2  # parenchyma, vessels
    assert alpha(tf, 40) == 0.0 and alpha(tf, 1000) == 0.0  # chest wall and bone out of the way


def test_ct_windows():
    c, w = CT_WINDOWS["brain"]
    tf = window_ramp(c, w, 0.8, -1024, 3071)
    assert alpha(tf, -1000) == alpha(tf, c - w / 2) == 0.0
    assert alpha(tf, c) == pytest.approx(0.4) and alpha(tf, c + w / 2) == alpha(tf, 3000) == pytest.approx(0.8)
    lung = window_ramp(*CT_WINDOWS["lung"], 1.0, -1024, 3071)  # -1350..150: already open at -1024
    assert alpha(lung, -1024) == pytest.approx(326 / 1500) and alpha(lung, -600) == pytest.approx(0.5)
    assert CT_WINDOWS["brain"] == (40.0, 80.0) and CT_WINDOWS["bone"][1] > CT_WINDOWS["soft_tissue"][1]
    with pytest.raises(ValueError, match="window width must be > 0"):
        window_ramp(40, 0, 0.5, -1024, 3071)


# ---- MRI and generic presets are placed by percentiles


@pytest.mark.parametrize("name", [*MRI_PRESETS, "generic", "grey"])
def test_percentile_presets_scale_with_data(name):
    p = pdict([3, 6, 56, 84, 97])
    a = preset(name, 0.0, 202.0, p)
    b = preset(name, 0.0, 2020.0, {k: 10 * v for k, v in p.items()})
    np.testing.assert_allclose(np.array(b.points)[:, 0], 10 * np.array(a.points)[:, 0])
    np.testing.assert_allclose(np.array(b.points)[:, 1:], np.array(a.points)[:, 1:])


def test_mri_brain_is_a_band():
    p = pdict([3, 6, 56, 84, 97])
    tf = preset("mri_brain", 0.0, 202.0, p)
    assert alpha(tf, 6) == 0.0 and alpha(tf, 20) == 0.0  # background, CSF
    assert alpha(tf, 84) >= 0.25
    assert alpha(tf, 200) < 0.1 < alpha(tf, 84)  # brightest (scalp fat) fades
    head = preset("mri_head", 0.0, 202.0, p)
    assert alpha(head, 200) > alpha(tf, 200)


def test_generic_ramp_by_percentiles():
    p = pdict([10, 20, 50, 90, 95])
    tf = preset("generic", 0.0, 100.0, p)
    xs = np.linspace(0, 100, 201)
    a = tf(xs)[:, 3]
    assert (a[xs <= 20] == 0).all() and (np.diff(a) >= 0).all()
    assert alpha(tf, 50) > 0 and alpha(tf, 95) > alpha(tf, 50)
    assert not tf.is_grey


def test_grey_unchanged():
    p = pdict([3, 6, 56, 84, 97])
    assert preset("grey", 0.0, 202.0, p) == ramp(6, 97, 0.25, 0.0, 202.0, name="grey")


# ---- custom control points


def test_custom_valid():
    tf = custom([[0, 0, 0, 0, 0], [100, 1, 0.5, 0, 0.8]], name="mine")
    assert tf.name == "mine" and alpha(tf, 50) == pytest.approx(0.4)
    assert custom([(5, 1, 1, 1, 1)]).points == ((5.0, 1.0, 1.0, 1.0, 1.0),)


@pytest.mark.parametrize(
    "points,msg",
    [
        ([[0, 0, 0, 0, 0], [0, 1, 1, 1, 1]], r"control point 1: positions must be strictly increasing, got 0 after 0"),
        ([[10, 0, 0, 0, 0], [5, 1, 1, 1, 1]], r"strictly increasing"),
        ([[0, 0, 0, 0, 1.5]], r"control point 0: r, g, b, a must lie in \[0, 1\]"),
        ([[0, -0.1, 0, 0, 0]], r"\[0, 1\]"),
        ([[0, 0, 0, 0]], r"control point 0 must be \(value, r, g, b, a\)"),
        ([[float("nan"), 0, 0, 0, 0]], r"finite"),
        ([["x", 0, 0, 0, 0]], r"must hold numbers"),
        ([], r"1 to 256 control points"),
        ([[i, 0, 0, 0, 0] for i in range(300)], r"1 to 256 control points"),
        (5, r"list of \(value, r, g, b, a\) rows"),
    ],
)
def test_custom_rejected(points, msg):
    with pytest.raises(ValueError, match=msg):
        custom(points)


def test_transfer_function_class_still_validates():
    with pytest.raises(ValueError, match="strictly increasing"):
        TransferFunction(((1, 0, 0, 0, 0), (1, 1, 1, 1, 1)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        TransferFunction(((1, 0, 0, 0, 2),))


# ---- renders


def small_head():
    """The built-in head, loaded, subsampled by 4 to 21 x 32 x 32 for a quick render."""
    from server.volumes import load_volume

    head = load_volume("mri_head")
    assert head.modality == "MRI" and head.shape == (84, 128, 128)
    return Volume(head.data[::4, ::4, ::4], tuple(4 * s for s in head.spacing), name="head4", modality="MRI")


def test_builtin_head_renders_with_each_mri_preset():
    head = small_head()
    images = {}
    for name in presets_for(head.modality):
        res = render(head, rx=90, tf=name, shading=(name == "mri_head"))
        img = res.image
        assert img.shape[2] == 4 and np.isfinite(img).all()
        covered = (img[..., 3] > 0.05).mean()
        assert 0.05 < covered < 0.9, (name, covered)  # the head is visible, not a solid block
        assert img[..., 3].max() > 0.5, name
        images[name] = img
    for name in MRI_PRESETS:
        assert not render(head, rx=90, tf=name).grey  # coloured presets
    assert np.abs(images["mri_head"] - images["mri_brain"]).max() > 0.1  # distinct presets


def test_ct_presets_render_hu_phantom():
    """A 24^3 CT phantom in HU: air, a soft-tissue ball (40 HU) around a bone core (1000 HU)."""
    n = 24
    idx = np.indices((n, n, n)).astype(np.float64)
    r = np.sqrt(sum((idx[i] - (n - 1) / 2) ** 2 for i in range(3)))
    hu = np.where(r < 10, 40.0, -1000.0)
    hu = np.where(r < 5, 1000.0, hu).astype(np.int16)
    vol = Volume(hu, modality="CT")
    area = {}
    for name in presets_for("CT"):
        img = render(vol, tf=name, classification="post").image
        area[name] = int((img[..., 3] > 0.3).sum())
    assert area["ct_bone"] > 0 and area["ct_soft_tissue"] > 2 * area["ct_bone"]  # bone only the core
    assert area["ct_lung"] < area["ct_soft_tissue"]  # soft tissue is transparent for lung
