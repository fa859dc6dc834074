"""server.storage: names, paths strictly inside the root, size-limited atomic uploads, deletes."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest

from server.readers import VolumeError
from server.storage import NAME_RE, AlreadyExists, NotFound, Storage, StorageError, TooLarge, validate_name


def npy_bytes(a) -> bytes:
    b = io.BytesIO()
    np.save(b, a)
    return b.getvalue()


@pytest.fixture
def store(tmp_path):
    return Storage(tmp_path / "root", max_bytes=4096)


@pytest.mark.parametrize("name", ["head", "a", "CT_1.nii.gz", "x-y.z", "9" * 64, "a..b"])
def test_valid_names(name):
    assert validate_name(name) == name


@pytest.mark.parametrize(
    "name",
    ["", ".", "..", ".hidden", "-x", "_x", "a/b", "a\\b", "../x", "/etc/passwd", "a b", "é", "a" * 65, "a\x00b", None, 3],
)
def test_invalid_names(name):
    with pytest.raises(StorageError, match="invalid volume name"):
        validate_name(name)


def test_name_regex_is_anchored():
    assert NAME_RE.pattern == r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
    assert validate_name("ok") and not NAME_RE.fullmatch("ok\n")


@pytest.mark.parametrize("rel", ["/etc/passwd", "../x", "a/../../x", "a/..", "..", "", ".", "x\x00y", "\\x", "C:/x"])
def test_resolve_rejects_escapes(store, rel):
    with pytest.raises(StorageError):
        store.resolve(rel)


def test_resolve_inside(store):
    assert store.resolve("series/IM1.dcm") == store.root / "series" / "IM1.dcm"
    assert store.path("head.nii") == store.root / "head.nii"


def test_symlink_escaping_root_rejected(store, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.npy").write_bytes(npy_bytes(np.zeros((2, 2, 2))))
    (store.root / "link").symlink_to(outside, target_is_directory=True)
    (store.root / "flink.npy").symlink_to(outside / "secret.npy")
    with pytest.raises(StorageError, match="outside the data root"):
        store.resolve("link/secret.npy")
    with pytest.raises(StorageError, match="outside the data root"):
        store.path("flink.npy")
    with pytest.raises(StorageError, match="outside the data root"):
        store.save("flink.npy", b"x", overwrite=True)
    assert store.names() == []  # escaping links are not listed
    store.delete("flink.npy")  # removes the link only
    assert (outside / "secret.npy").exists() and not (store.root / "flink.npy").is_symlink()


def test_save_list_delete(store):
    p = store.save("a.npy", npy_bytes(np.ones((2, 2, 2), np.uint8)))
    assert p.parent == store.root and p.is_file()
    store.save("b.bin", [b"ab", b"cd"])
    store.save("c.bin", io.BytesIO(b"xyz"))
    assert store.names() == ["a.npy", "b.bin", "c.bin"]
    assert (store.root / "b.bin").read_bytes() == b"abcd"
    with pytest.raises(AlreadyExists):
        store.save("a.npy", b"new")
    store.save("a.npy", b"new", overwrite=True)
    assert (store.root / "a.npy").read_bytes() == b"new"
    store.delete("b.bin")
    assert store.names() == ["a.npy", "c.bin"]
    with pytest.raises(NotFound):
        store.delete("b.bin")
    with pytest.raises(StorageError, match="invalid volume name"):
        store.delete("../root")


def test_size_limit_and_empty_leave_nothing(store):
    with pytest.raises(TooLarge, match="exceeds the upload limit of 4,096 bytes"):
        store.save("big.bin", (b"x" * 1000 for _ in range(5)))
    with pytest.raises(StorageError, match="empty"):
        store.save("e.bin", b"")
    assert list(store.root.iterdir()) == []  # no partial or temporary files left


def test_save_series_and_delete(store):
    files = {"IM2": b"b" * 10, "IM1": b"a" * 10}
    p = store.save_series("ser", files)
    assert p.is_dir() and sorted(x.name for x in p.iterdir()) == ["IM1", "IM2"]
    with pytest.raises(AlreadyExists):
        store.save_series("ser", files)
    with pytest.raises(StorageError, match="invalid file name '../x'"):
        store.save_series("ser2", {"../x": b"1"})
    with pytest.raises(TooLarge):
        store.save_series("ser3", {"a": b"x" * 3000, "b": b"x" * 3000})  # together over the limit
    assert store.names() == ["ser"]
    store.delete("ser")
    assert list(store.root.iterdir()) == []


def test_ingest_keeps_good_and_removes_bad(store):
    v = store.ingest("good.npy", npy_bytes(np.ones((2, 3, 4), np.uint8)))
    assert v.name == "good.npy" and v.shape == (2, 3, 4)
    with pytest.raises(VolumeError, match="truncated"):
        store.ingest("bad.npy", npy_bytes(np.ones((4, 4, 4), np.float32))[:-8])
    with pytest.raises(VolumeError, match="exceeds the limit"):
        store.ingest("huge.npy", npy_bytes(np.ones((4, 4, 4), np.uint8)), max_voxels=10)
    assert store.names() == ["good.npy"]  # the rejected uploads are gone, the good one stays


def test_root_created_and_resolved(tmp_path):
    os.symlink(tmp_path, tmp_path / "alias")
    s = Storage(tmp_path / "alias" / "deep" / "root")
    assert s.root == (tmp_path / "deep" / "root").resolve() and s.root.is_dir()
    with pytest.raises(ValueError, match="max_bytes"):
        Storage(tmp_path, max_bytes=0)
