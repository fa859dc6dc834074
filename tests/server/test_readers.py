"""server.readers: round trips through files written by nibabel, pynrrd and pydicom, and
every rejection (each must raise VolumeError naming the problem)."""

from __future__ import annotations

import gzip

import nibabel as nib
import nrrd
import numpy as np
import pydicom
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.encaps import encapsulate
from pydicom.uid import (
    CTImageStorage,
    ExplicitVRLittleEndian,
    HTJ2KLossless,
    JPEG2000Lossless,
    JPEGLSLossless,
    JPEGLSNearLossless,
    MRImageStorage,
    generate_uid,
)

from server import readers
from server.readers import VolumeError, read_volume

RNG = np.random.default_rng(5)


# ------------------------------------------------------------------------------------------
# NIfTI
# ------------------------------------------------------------------------------------------

# voxel axis i -> world -x (3 mm), j -> +z (2 mm), k -> +y (1.5 mm): permuted and flipped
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


# ------------------------------------------------------------------------------------------
# NRRD
# ------------------------------------------------------------------------------------------


def test_nrrd_space_directions(tmp_path):
    a = RNG.integers(-1000, 2000, size=(3, 4, 5)).astype(np.int16)  # [z, y, x]
    f = tmp_path / "ct.nrrd"
    # header fields are in NRRD axis order, fastest (x) first
    dirs = np.array([[0.6, 0.0, 0.0], [0.0, 0.0, 0.7], [0.0, -2.0, 0.0]])
    nrrd.write(str(f), a, {"space": "left-posterior-superior", "space directions": dirs}, index_order="C")
    v = read_volume(f)
    np.testing.assert_array_equal(v.data, a)
    assert v.data.dtype == np.int16
    np.testing.assert_allclose(v.spacing, (2.0, 0.7, 0.6))
    assert v.name == "ct" and v.modality == "unknown"


def test_nhdr_detached_spacings(tmp_path):
    a = RNG.random((4, 3, 2)).astype(np.float32)
    f = tmp_path / "vol.nhdr"
    nrrd.write(str(f), a, {"spacings": [0.5, 0.25, 3.0]}, index_order="C", detached_header=True)
    assert len(list(tmp_path.iterdir())) == 2  # header + data file
    v = read_volume(f)
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (3.0, 0.25, 0.5)


def test_nrrd_rejections(tmp_path):
    a = np.zeros((4, 4, 4), np.uint16)
    f = tmp_path / "t.nrrd"
    nrrd.write(str(f), a, {"encoding": "raw"}, index_order="C")
    f.write_bytes(f.read_bytes()[:-10])
    with pytest.raises(VolumeError, match=r"t\.nrrd.*truncated"):
        read_volume(f)
    g = tmp_path / "two.nrrd"
    nrrd.write(str(g), np.zeros((4, 4), np.uint8), index_order="C")
    with pytest.raises(VolumeError, match=r"2 dimensions.*expected a 3-D"):
        read_volume(g)
    with pytest.raises(VolumeError, match=r"exceeds the limit"):
        nrrd.write(str(f), a, index_order="C")
        read_volume(f, max_voxels=10)


def test_nhdr_data_file_outside_directory_rejected(tmp_path):
    outside = tmp_path / "secret.raw"
    outside.write_bytes(bytes(8))
    sub = tmp_path / "up"
    sub.mkdir()
    hdr = sub / "evil.nhdr"
    hdr.write_text("NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: ../secret.raw\n\n")
    with pytest.raises(VolumeError, match=r"data file '\.\./secret\.raw' must lie in the header's directory"):
        read_volume(hdr)
    hdr.write_text(f"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: {outside}\n\n")
    with pytest.raises(VolumeError, match=r"must lie in the header's directory"):
        read_volume(hdr)


# ------------------------------------------------------------------------------------------
# DICOM
# ------------------------------------------------------------------------------------------


def _rotation(ax_deg, az_deg):
    a, b = np.radians(ax_deg), np.radians(az_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    return rx @ rz


def _ds_str(x):
    return f"{x:.6f}"


def write_slice(
    path,
    pixels,
    *,
    ipp,
    iop,
    ps=(0.7, 0.8),
    slope=1.0,
    inter=0.0,
    modality="CT",
    series_uid,
    instance=1,
    ts=ExplicitVRLittleEndian,
    pixel_bytes=None,
):
    meta = FileMetaDataset()
    sop_class = CTImageStorage if modality == "CT" else MRImageStorage
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ts
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID = "1.2.3.4"
    ds.SeriesInstanceUID = series_uid
    ds.Modality = modality
    ds.InstanceNumber = instance
    ds.ImagePositionPatient = [_ds_str(x) for x in ipp]
    ds.ImageOrientationPatient = [_ds_str(x) for x in iop]
    ds.PixelSpacing = [_ds_str(x) for x in ps]
    ds.SliceThickness = "2.5"
    ds.RescaleSlope = _ds_str(slope)
    ds.RescaleIntercept = _ds_str(inter)
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 1 if pixels.dtype.kind == "i" else 0
    if pixel_bytes is None:
        ds.PixelData = pixels.tobytes()
    else:
        ds.PixelData = pixel_bytes
        ds["PixelData"].VR = "OB"
        if ts.is_compressed:
            ds["PixelData"].is_undefined_length = True
    ds.save_as(path, enforce_file_format=True)


ORDER = (3, 0, 4, 1, 2)  # file name / InstanceNumber of the slice at sorted position k
STEP = 2.5


def make_series(d, *, n=5, shape=(6, 7), modality="CT", slope=0.5, inter=-1024.0, dtype=np.uint16, skip=(), per_slice=None, series_uid="1.2.3.4.5"):
    """A series with an oblique orientation, shuffled names and InstanceNumbers.

    Returns the expected [z, y, x] volume after rescaling, in order along the normal.
    """
    d.mkdir(parents=True, exist_ok=True)
    R = _rotation(30.0, 20.0)
    row, col, normal = R[:, 0], R[:, 1], R[:, 2]
    iop = [*row, *col]
    origin = np.array([-40.0, 12.5, 100.0])
    per_slice = per_slice or {}
    want = []
    base = np.arange(shape[0] * shape[1]).reshape(shape)
    for k in range(n):
        pix = (base + 100 * k + 10).astype(dtype)
        want.append(pix.astype(np.float64) * slope + inter)
        if k in skip:
            continue
        # the positions run *against* the file names: ORDER maps k to a shuffled label
        label = ORDER[k % len(ORDER)] + 10 * (k // len(ORDER))
        kw = dict(ipp=origin + k * STEP * normal, iop=iop, slope=slope, inter=inter, modality=modality, series_uid=series_uid, instance=n - label)
        kw.update(per_slice.get(k, {}))
        write_slice(d / f"IM{label:04d}.dcm", pix, **kw)
    return np.stack(want)


def test_dicom_series_sorted_by_position_and_rescaled(tmp_path):
    d = tmp_path / "series"
    want = make_series(d)
    names = sorted(p.name for p in d.iterdir())
    by_instance = sorted(d.iterdir(), key=lambda p: pydicom.dcmread(p).InstanceNumber)
    # neither the file names nor the InstanceNumbers give the slice order
    assert [p.name for p in by_instance] != names
    v = read_volume(d)
    assert v.shape == (5, 6, 7)
    np.testing.assert_allclose(v.data, want, atol=1e-4)
    assert v.data.min() < -900  # Hounsfield units (raw 10.. * 0.5 - 1024)
    np.testing.assert_allclose(v.spacing, (STEP, 0.7, 0.8), rtol=1e-5)
    assert v.modality == "CT" and v.name == "series"


def test_dicom_integer_rescale_and_mr(tmp_path):
    want = make_series(tmp_path / "ct", slope=1.0, inter=-1024.0)
    v = read_volume(tmp_path / "ct")
    assert v.data.dtype == np.int16
    np.testing.assert_array_equal(v.data, want)
    want = make_series(tmp_path / "mr", modality="MR", slope=1.0, inter=0.0, dtype=np.int16)
    v = read_volume(tmp_path / "mr")
    assert v.modality == "MRI" and v.data.dtype == np.int16
    np.testing.assert_array_equal(v.data, want)


def test_dicom_per_slice_rescale(tmp_path):
    d = tmp_path / "s"
    make_series(d, n=3, per_slice={1: {"slope": 2.0, "inter": 5.0}})
    v = read_volume(d)
    raw1 = np.arange(42).reshape(6, 7) + 110
    np.testing.assert_allclose(v.data[1], raw1 * 2.0 + 5.0)
    np.testing.assert_allclose(v.data[0], (np.arange(42).reshape(6, 7) + 10) * 0.5 - 1024)


def test_dicom_mixed_series(tmp_path):
    d = tmp_path / "mixed"
    make_series(d, per_slice={2: {"series_uid": "9.9.9"}})
    with pytest.raises(VolumeError, match=r"mixed series: the directory holds 2 DICOM series"):
        read_volume(d)


def test_dicom_missing_slice(tmp_path):
    d = tmp_path / "gap"
    make_series(d, n=6, skip=(3,))
    with pytest.raises(VolumeError, match=r"missing slices: 1 slice\(s\) missing"):
        read_volume(d)


def test_dicom_differing_orientation(tmp_path):
    d = tmp_path / "orient"
    make_series(d, per_slice={1: {"iop": [1.0, 0, 0, 0, 1.0, 0]}})
    with pytest.raises(VolumeError, match=r"differing orientations"):
        read_volume(d)


def test_dicom_duplicate_and_sheared(tmp_path):
    d = tmp_path / "dup"
    make_series(d, n=3)
    f = next(iter(sorted(d.iterdir())))
    (d / "copy.dcm").write_bytes(f.read_bytes())
    with pytest.raises(VolumeError, match=r"duplicate slice position"):
        read_volume(d)
    e = tmp_path / "tilt"
    R = _rotation(30.0, 20.0)
    make_series(e, n=3, per_slice={2: {"ipp": np.array([-40.0, 12.5, 100.0]) + 2 * STEP * R[:, 2] + 3.0 * R[:, 1]}})
    with pytest.raises(VolumeError, match=r"not stacked along the slice normal"):
        read_volume(e)


def _undecodable_syntax():
    from pydicom.pixels import get_decoder

    for ts in (JPEGLSLossless, JPEGLSNearLossless, HTJ2KLossless):
        if not get_decoder(ts).is_available:
            return ts
    return None


def test_dicom_compressed_without_decoder(tmp_path):
    ts = _undecodable_syntax()
    if ts is None:
        pytest.skip("every candidate transfer syntax has a decoder installed here")
    d = tmp_path / "jls"
    d.mkdir()
    pix = np.zeros((6, 7), np.uint16)
    write_slice(d / "a.dcm", pix, ipp=(0, 0, 0), iop=(1, 0, 0, 0, 1, 0), series_uid="1.2",
                ts=ts, pixel_bytes=encapsulate([b"\xff\xd8 bogus \xff\xd9"]))
    with pytest.raises(VolumeError, match=rf"a\.dcm has compressed pixel data in transfer syntax {ts.name}.*no decoder"):
        read_volume(d)


def test_dicom_compressed_bogus_jpeg2000_names_syntax(tmp_path):
    d = tmp_path / "j2k"
    d.mkdir()
    pix = np.zeros((6, 7), np.uint16)
    write_slice(d / "a.dcm", pix, ipp=(0, 0, 0), iop=(1, 0, 0, 0, 1, 0), series_uid="1.2", ts=JPEG2000Lossless,
                pixel_bytes=encapsulate([b"\x00\x01 not a codestream " * 4]))
    with pytest.raises(VolumeError, match=r"JPEG 2000 Image Compression \(Lossless Only\)"):
        read_volume(d)


def test_dicom_other_rejections(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(VolumeError, match=r"no DICOM files"):
        read_volume(empty)
    d = tmp_path / "junk"
    make_series(d, n=3)
    with pytest.raises(VolumeError, match=r"exceeds the limit"):
        read_volume(d, max_voxels=3 * 6 * 7 - 1)
    one = next(iter(sorted(d.iterdir())))
    with pytest.raises(VolumeError, match=r"single DICOM file; pass the directory"):
        read_volume(one)
    (d / "notes.txt").write_text("hello")
    with pytest.raises(VolumeError, match=r"notes\.txt is not a DICOM file"):
        read_volume(d)


def test_dicom_truncated_pixel_data(tmp_path):
    d = tmp_path / "short"
    make_series(d, n=3)
    f = sorted(d.iterdir())[1]
    f.write_bytes(f.read_bytes()[:-20])
    with pytest.raises(VolumeError, match=rf"short: {f.name}: cannot decode pixel data.*less than expected"):
        read_volume(d)


# ------------------------------------------------------------------------------------------
# .npy and raw
# ------------------------------------------------------------------------------------------


def test_npy_round_trip(tmp_path):
    a = RNG.random((3, 4, 5)).astype(np.float32)
    f = tmp_path / "a.npy"
    np.save(f, np.asfortranarray(a))
    v = read_volume(f)
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (1.0, 1.0, 1.0) and v.name == "a"
    assert read_volume(f, raw_spacing=(2, 1, 1)).spacing == (2.0, 1.0, 1.0)
    b = tmp_path / "b.npy"
    np.save(b, a.astype(">u2"))
    assert read_volume(b).data.dtype == np.dtype("u2")


def test_npy_rejections(tmp_path):
    f = tmp_path / "t.npy"
    np.save(f, np.zeros((8, 8, 8), np.float32))
    f.write_bytes(f.read_bytes()[:-4])
    with pytest.raises(VolumeError, match=r"t\.npy: truncated \.npy file"):
        read_volume(f)
    g = tmp_path / "flat.npy"
    np.save(g, np.zeros((8, 8), np.float32))
    with pytest.raises(VolumeError, match=r"shape \(8, 8\); expected 3-D"):
        read_volume(g)
    h = tmp_path / "obj.npy"
    np.save(h, np.array([[[{"a": 1}]]], dtype=object), allow_pickle=True)
    with pytest.raises(VolumeError, match=r"pickle"):
        read_volume(h)
    with pytest.raises(VolumeError, match=r"512 voxels exceeds"):
        np.save(f, np.zeros((8, 8, 8), np.uint8))
        read_volume(f, max_voxels=100)


def test_raw_round_trip_big_endian(tmp_path):
    a = RNG.integers(0, 4000, size=(3, 4, 5)).astype(">u2")
    f = tmp_path / "ct.raw"
    a.tofile(f)
    v = read_volume(f, raw_shape=(3, 4, 5), raw_dtype=">u2", raw_spacing=(2.0, 0.5, 0.5))
    np.testing.assert_array_equal(v.data, a)
    assert v.data.dtype.isnative and v.spacing == (2.0, 0.5, 0.5) and v.name == "ct"


def test_raw_rejections(tmp_path):
    f = tmp_path / "v.raw"
    np.zeros((3, 4, 5), np.uint8).tofile(f)
    kw = dict(raw_shape=(3, 4, 5), raw_dtype="uint16", raw_spacing=(1, 1, 1))
    with pytest.raises(VolumeError, match=r"truncated raw file: 60 bytes, expected 120"):
        read_volume(f, **kw)
    with pytest.raises(VolumeError, match=r"60 bytes but shape \(3, 4, 4\) uint8 needs 48"):
        read_volume(f, raw_shape=(3, 4, 4), raw_dtype="u1", raw_spacing=(1, 1, 1))
    with pytest.raises(VolumeError, match=r"missing: raw_spacing"):
        read_volume(f, raw_shape=(3, 4, 5), raw_dtype="u1")
    with pytest.raises(VolumeError, match=r"needs raw_shape, raw_dtype and raw_spacing"):
        read_volume(f)
    with pytest.raises(VolumeError, match=r"not a numpy dtype"):
        read_volume(f, raw_shape=(3, 4, 5), raw_dtype="pixels", raw_spacing=(1, 1, 1))
    with pytest.raises(VolumeError, match=r"spacing must be three positive"):
        read_volume(f, raw_shape=(3, 4, 5), raw_dtype="u1", raw_spacing=(1, 0, 1))
    with pytest.raises(VolumeError, match=r"60 voxels exceeds the limit of 59"):
        read_volume(f, raw_shape=(3, 4, 5), raw_dtype="u1", raw_spacing=(1, 1, 1), max_voxels=59)


# ------------------------------------------------------------------------------------------
# dispatch
# ------------------------------------------------------------------------------------------


def test_dispatch_by_content_not_name(tmp_path):
    f = tmp_path / "actually_npy.nii"
    with open(f, "wb") as fh:
        np.save(fh, np.ones((2, 2, 2), np.uint8))
    assert readers.sniff(f) == "npy"
    assert read_volume(f).shape == (2, 2, 2)
    g = tmp_path / "noext"
    nib.save(nib.Nifti1Image(np.ones((2, 3, 4), np.uint8), np.eye(4)), tmp_path / "x.nii")
    g.write_bytes((tmp_path / "x.nii").read_bytes())
    assert readers.sniff(g) == "nifti" and read_volume(g).shape == (4, 3, 2)


def test_unsupported_empty_missing(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("not a volume")
    with pytest.raises(VolumeError, match=r"notes\.txt: unsupported or unrecognised volume format"):
        read_volume(f)
    e = tmp_path / "e.nii"
    e.write_bytes(b"")
    with pytest.raises(VolumeError, match=r"e\.nii: file is empty"):
        read_volume(e)
    bad = tmp_path / "bad.nii"
    bad.write_bytes(b"\x00" * 400)
    with pytest.raises(VolumeError, match=r"bad\.nii: not a readable NIfTI file"):
        read_volume(bad)
    with pytest.raises(VolumeError, match=r"nope\.nii: no such file"):
        read_volume(tmp_path / "nope.nii")
    with pytest.raises(ValueError, match=r"max_voxels must be a positive integer"):
        read_volume(f, max_voxels=0)


def test_load_volume_uses_readers(tmp_path):
    from server.volumes import load_volume

    f = tmp_path / "h.nii.gz"
    nib.save(nib.Nifti1Image(np.ones((2, 3, 4), np.int16), np.diag([1, 2, 3, 1.0])), f)
    v = load_volume(str(f))
    assert v.shape == (4, 3, 2) and v.spacing == (3.0, 2.0, 1.0)
    with pytest.raises(ValueError, match=r"unsupported"):
        (tmp_path / "x.txt").write_text("x")
        load_volume(str(tmp_path / "x.txt"))
