"""server.readers.npy: .npy and raw round trips, and every rejection."""

from __future__ import annotations

import numpy as np
import pytest

from server.readers import VolumeError, read_volume

RNG = np.random.default_rng(5)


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
