"""server.readers.dicom: series written slice by slice with pydicom
(tests/server/readers/dicom_series.py), and every rejection."""

from __future__ import annotations

import numpy as np
import pydicom
import pytest
from pydicom.encaps import encapsulate
from pydicom.uid import HTJ2KLossless, JPEG2000Lossless, JPEGLSLossless, JPEGLSNearLossless

from server.readers import VolumeError, read_volume
from tests.server.readers.dicom_series import STEP, rotation, make_series, write_slice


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
    R = rotation(30.0, 20.0)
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


def test_dicom_series_of_tiny_images_is_refused_at_the_first_file(tmp_path):
    from server.readers.dicom import MIN_SLICE_SIDE

    for k in range(3):
        write_slice(tmp_path / f"IM{k}.dcm", np.zeros((2, 2), np.uint16), ipp=(0.0, 0.0, k), iop=(1, 0, 0, 0, 1, 0),
                    series_uid="1.2.3")
    with pytest.raises(VolumeError, match=f"IM0.dcm is an image of 2 x 2 pixels.*at least {MIN_SLICE_SIDE} x"):
        read_volume(tmp_path)
    make_series(tmp_path / "ok", shape=(MIN_SLICE_SIDE, MIN_SLICE_SIDE))  # the smallest allowed still reads
    assert read_volume(tmp_path / "ok").data.shape[1:] == (MIN_SLICE_SIDE, MIN_SLICE_SIDE)
