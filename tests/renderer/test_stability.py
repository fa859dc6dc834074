"""Hard cases stay numerically stable: every special angle, shape and dtype."""

from __future__ import annotations

import math

import numpy as np
import pytest

from renderer.params import RenderParams
from renderer.pipeline import render
from renderer.volume import Volume
from tests.conftest import SHAPES, SPECIAL_ANGLES, angle_triples


def check_image(res, nvox):
    img = res.image
    assert np.isfinite(img).all()
    assert img.min() >= 0.0 and img.max() <= 1.0
    assert (img[..., :3] <= img[..., 3:4] + 1e-6).all()  # associated colour never exceeds alpha
    if not res.info["octree_used"]:
        assert res.samples == nvox  # every object voxel resampled exactly once


@pytest.mark.parametrize("shape", SHAPES)
def test_all_special_angles_finite(shape, rng):
    vol = Volume(rng.uniform(0, 1, shape).astype(np.float32))
    for i, angles in enumerate(angle_triples()):
        # cycle through the scene types so every combination is hit on some angle
        filt = ("zoh", "trilinear")[i % 2]
        cls = ("pre", "post")[(i // 2) % 2]
        mode = ("composite", "composite", "mip", "average", "minip")[i % 5]
        res = render(vol, RenderParams(*angles, mode=mode, filter=filt, classification=cls, shading=bool(i % 3)))
        check_image(res, vol.data.size)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.float32, np.float64])
def test_dtypes_render_the_same(dtype):
    """Integer and float inputs with the same values give the same image (1e-6)."""
    base = np.zeros((12, 13, 14))
    base[3:9, 4:10, 2:12] = 100.0
    base[5:7, 5:8, 4:9] = 200.0
    if np.dtype(dtype).kind == "i" and np.dtype(dtype).itemsize == 2:
        base = base - 50.0  # exercise negative values for int16
    # exact normals: float volumes shade the classified voxels exactly, integer ones would
    # default to the quantised normals (held to the exact path in test_normals.py)
    p = RenderParams(25, -40, 10, shading=True, tf="mri_head", normals="exact")
    ref = render(Volume(base.astype(np.float64)), p)
    res = render(Volume(base.astype(dtype)), p)
    check_image(res, base.size)
    assert np.abs(res.image - ref.image).max() <= 1e-6


@pytest.mark.parametrize("bad", [np.zeros((0, 4, 4)), np.zeros((4, 4)), np.zeros((2, 2, 2, 2)), np.zeros(5)])
def test_empty_or_not_3d_raises(bad):
    with pytest.raises(ValueError, match="3-D|empty"):
        Volume(bad)


def test_nan_and_inf_voxels_rejected():
    a = np.ones((4, 4, 4), np.float32)
    a[1, 2, 3] = np.nan
    a[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="2 NaN or infinite"):
        Volume(a)


@pytest.mark.parametrize("field,value", [("rx", math.nan), ("ry", math.inf), ("rz", -math.inf)])
def test_nan_inf_angles_raise(field, value):
    with pytest.raises(ValueError, match=field):
        RenderParams(**{field: value})


def _diff(a, b):
    return float(np.sqrt(np.mean((a.image - b.image) ** 2)))


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("at,eps", [(90.0, 1e-6), (-90.0, 1e-6), (180.0, 1e-9)])
def test_continuous_across_the_interval_switch(axis, at, eps, rng):
    """Crossing |theta| = 90 (the paper's interval switch) or 180 changes the image by no
    more than a 0.01-degree step on the same side does (measured: ~1e-8 vs ~5e-5 RMS).  The volume is dense to its border
    (random values everywhere), so ownership differences at the boundary would show."""
    vol = Volume(rng.uniform(0, 1, (14, 15, 16)).astype(np.float32))

    def img(angle):
        ang = [10.0, -20.0, 30.0]
        ang[axis] = angle
        return render(vol, RenderParams(*ang, tf="grey", filter="trilinear"))

    below, above = img(at - eps), img(at + eps)
    assert below.image.shape == above.image.shape
    cross = _diff(below, above)
    step = min(_diff(img(at - eps - 0.01), below), _diff(above, img(at + eps + 0.01)))
    assert cross <= step, (cross, step)


def test_default_early_termination_costs_at_most_one_percent_opacity():
    """ert = 0.99 (the default) stops a ray once 99 % opaque: what it leaves out weighs at
    most 1 - 0.99 per channel (2.55/255), and on the real head it saves samples."""
    from server.volumes import builtin_head

    head = builtin_head()
    p = RenderParams(90, 0, 0, tf="mri_head", shading=True)
    assert p.ert == 0.99
    full, cut = render(head, p.with_(ert=1.0)), render(head, p)
    assert np.abs(cut.image - full.image).max() <= 0.01 + 1e-6
    assert cut.samples < 0.9 * full.samples
