"""server.readers.nrrd: round trips through files written by pynrrd, and every rejection."""

from __future__ import annotations

import nrrd
import numpy as np
import pytest

from server.readers import VolumeError, read_volume

RNG = np.random.default_rng(5)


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
