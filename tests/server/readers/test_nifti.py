"""server.readers.nifti: round trips through files written by nibabel, and every rejection
(each must raise VolumeError naming the problem)."""

from __future__ import annotations

import gzip

import nibabel as nib
import numpy as np
import pytest

from server.readers import VolumeError, read_volume

RNG = np.random.default_rng(5)


PERMUTED_AFFINE = np.array(
    [[-3.0, 0, 0, 10.0], [0, 0, 1.5, -5.0], [0, 2.0, 0, 7.0], [0, 0, 0, 1.0]]
)


def expected_canonical_zyx(a):
    """Hand-derived [z, y, x] RAS+ array for PERMUTED_AFFINE data ``a[i, j, k]``.

    x (R) = reversed i, y (A) = k, z (S) = j, so out[z, y, x] = a[ni - 1 - x, z, y].
    """
    return np.flip(a, axis=0).transpose(1, 2, 0)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_nifti_round_trip_reorients_and_scales(tmp_path, suffix):
    raw = RNG.integers(-500, 500, size=(4, 5, 6)).astype(np.int16)
    img = nib.Nifti1Image(raw, PERMUTED_AFFINE)
    img.header.set_slope_inter(2.5, -100.0)
    f = tmp_path / f"head{suffix}"
    nib.save(img, f)
    assert nib.load(f).dataobj.slope == 2.5  # the file really carries the scaling

    v = read_volume(f)
    want = expected_canonical_zyx(raw.astype(np.float64) * 2.5 - 100.0)
    assert v.data.shape == want.shape == (5, 6, 4)
    np.testing.assert_allclose(v.data, want, rtol=0, atol=1e-3)
    assert v.spacing == (2.0, 1.5, 3.0)  # (dz, dy, dx) after the permutation
    assert v.name == "head" and v.modality == "unknown"
    assert read_volume(f, modality="MRI").modality == "MRI"


def test_nifti_unscaled_keeps_dtype_and_canonical_identity(tmp_path):
    raw = RNG.integers(0, 255, size=(6, 5, 4)).astype(np.uint8)
    f = tmp_path / "plain.nii"
    nib.save(nib.Nifti1Image(raw, np.diag([0.5, 0.75, 1.25, 1.0])), f)
    v = read_volume(f)
    assert v.data.dtype == np.uint8
    np.testing.assert_array_equal(v.data, raw.transpose(2, 1, 0))
    assert v.spacing == (1.25, 0.75, 0.5)


def test_nifti_4d_singleton_is_squeezed_but_series_rejected(tmp_path):
    f1, f4 = tmp_path / "one.nii", tmp_path / "four.nii"
    nib.save(nib.Nifti1Image(np.ones((3, 3, 3, 1), np.float32), np.eye(4)), f1)
    nib.save(nib.Nifti1Image(np.ones((3, 3, 3, 4), np.float32), np.eye(4)), f4)
    assert read_volume(f1).shape == (3, 3, 3)
    with pytest.raises(VolumeError, match=r"four\.nii.*expected a 3-D volume.*4 volumes"):
        read_volume(f4)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_nifti_truncated(tmp_path, suffix):
    f = tmp_path / f"cut{suffix}"
    nib.save(nib.Nifti1Image(RNG.random((8, 8, 8)).astype(np.float32), np.eye(4)), f)
    if suffix == ".nii":
        f.write_bytes(f.read_bytes()[:-100])
    else:  # a gzip stream cut in the data: header intact, data short
        full = gzip.decompress(f.read_bytes())
        f.write_bytes(gzip.compress(full[: len(full) - 100]))
    with pytest.raises(VolumeError, match=r"cut\.nii.*truncated"):
        read_volume(f)


def test_nifti_nan_and_voxel_limit(tmp_path):
    a = np.zeros((4, 4, 4), np.float32)
    a[1, 2, 3] = np.nan
    f = tmp_path / "nan.nii"
    nib.save(nib.Nifti1Image(a, np.eye(4)), f)
    with pytest.raises(VolumeError, match=r"nan\.nii.*1 NaN"):
        read_volume(f)
    g = tmp_path / "big.nii"
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 4), np.uint8), np.eye(4)), g)
    with pytest.raises(VolumeError, match=r"big\.nii.*64 voxels exceeds the limit of 63"):
        read_volume(g, max_voxels=63)
    assert read_volume(g, max_voxels=64).shape == (4, 4, 4)
