"""server.readers.read_volume: dispatch by content before name, and what no reader takes."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest

from server import readers
from server.readers import VolumeError, read_volume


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
