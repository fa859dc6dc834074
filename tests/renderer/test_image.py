"""renderer.image: PNG is lossless (Pillow reads back exactly the 8-bit picture), grey renders
become one-channel pictures, and the formats refuse what they cannot hold."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from renderer import image


@pytest.fixture
def rgba():
    rng = np.random.default_rng(3)
    a = rng.random((37, 53, 4)).astype(np.float32)
    a[:5] = 0.0  # a black band: runs for the run-length strategy
    a[5:9, :, :3] = 1.5  # over-exposed: clipped to 255
    return a


@pytest.mark.parametrize("grey", [False, True])
@pytest.mark.parametrize("size", [None, 64])
def test_png_decodes_to_exactly_the_picture(rgba, grey, size):
    if grey:
        rgba[..., 1] = rgba[..., 2] = rgba[..., 0]
    want = np.asarray(image.to_pil(rgba, size, grey))
    got = np.asarray(Image.open(io.BytesIO(image.encode(rgba, "png", size, grey))))
    assert got.dtype == np.uint8 and got.shape == want.shape
    assert got.ndim == (2 if grey else 3)
    assert np.array_equal(got, want)


def test_to_uint8_rounds_and_clips(rgba):
    u8 = image.to_uint8(rgba, grey=False)
    assert np.array_equal(u8, np.rint(np.clip(rgba[..., :3], 0, 1) * 255).astype(np.uint8))
    assert (u8[5:9] == 255).all() and (u8[:5] == 0).all()


def test_bad_format_and_size_are_refused(rgba):
    with pytest.raises(ValueError, match="format must be one of"):
        image.encode(rgba, "jpeg")
    with pytest.raises(ValueError, match="size must be an integer"):
        image.encode(rgba, "png", 8)
    with pytest.raises(ValueError, match="size applies to png and gif only"):
        image.encode(rgba, "npy", 64)


@pytest.mark.parametrize("shape", [(1, 1), (1, 301), (301, 1), (257, 3), (96, 1024)])
@pytest.mark.parametrize("grey", [False, True])
def test_png_of_any_shape_decodes_exactly(shape, grey):
    """Colour and grey pictures go through different PNG writers: both must hold odd,
    one-pixel-wide and wide pictures exactly (Pillow's decoder is the judge)."""
    rng = np.random.default_rng(shape[0] * 7919 + shape[1])
    rgba = rng.random((*shape, 4)).astype(np.float32)
    rgba[:, : shape[1] // 2] = np.round(rgba[:, : shape[1] // 2] * 4) / 4  # runs and repeats
    if grey:
        rgba[..., 1] = rgba[..., 2] = rgba[..., 0]
    want = image.to_uint8(rgba, grey)
    got = np.asarray(Image.open(io.BytesIO(image.encode(rgba, "png", None, grey))))
    assert got.shape == want.shape and np.array_equal(got, want)


@pytest.mark.parametrize("channels", [1, 3])
def test_quantise_kernel_equals_its_numpy_twin(channels):
    """The kernel and the numpy expression give the same bytes, over the whole float32 range
    around [0, 1]: the halves between two levels (ties round to even), values just inside and
    outside the ends, and +-inf."""
    from renderer._kernels import quantise, quantise_ref

    rng = np.random.default_rng(11)
    a = rng.uniform(-0.25, 1.25, (61, 47, 4)).astype(np.float32)
    ties = ((np.arange(256, dtype=np.float32) + np.float32(0.5)) / np.float32(255.0)).astype(np.float32)
    a[0, :47, 0] = ties[:47]
    a[1, :, :3] = np.array([np.inf, -np.inf, np.nextafter(np.float32(1), np.float32(2))], np.float32)
    a[2, :, :3] = np.array([np.nextafter(np.float32(0), np.float32(-1)), np.float32(0), np.float32(1)], np.float32)
    want = np.empty((61, 47, channels), np.uint8)
    got = np.empty_like(want)
    quantise_ref.quantise(a, want)
    quantise.quantise(a, got)
    assert np.array_equal(got, want)
    assert np.array_equal(got[1, 0], [255, 0, 255][:channels]) and np.array_equal(got[2, 0], [0, 0, 255][:channels])
    nan = a.copy()
    nan[3, 3, :] = np.nan
    quantise.quantise(nan, got)
    assert (got[3, 3] == 0).all()


def test_to_uint8_of_other_dtypes_and_layouts(rgba):
    """A float64 render, a non-contiguous view or a read-only array goes through the twin
    (no second numba type to compile in a worker) and gives the same bytes; the kernel
    compiles one type only."""
    from renderer._kernels import quantise

    want = image.to_uint8(rgba, grey=False)
    assert np.array_equal(image.to_uint8(rgba.astype(np.float64), grey=False), want)
    wide = np.zeros((rgba.shape[0], rgba.shape[1] * 2, 4), np.float32)
    wide[:, ::2] = rgba
    assert np.array_equal(image.to_uint8(wide[:, ::2], grey=False), want)
    ro = rgba.copy()
    ro.flags.writeable = False
    assert np.array_equal(image.to_uint8(ro, grey=False), want)
    if hasattr(quantise.quantise, "signatures"):  # not under NUMBA_DISABLE_JIT
        assert len(quantise.quantise.signatures) == 1
