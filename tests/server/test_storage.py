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


# ---- streamed uploads (Staging) and what the render server may read (source) -------------


def test_staging_streams_into_the_root_and_commits_atomically(store):
    with store.stage() as sg:
        assert sg.dir.parent == store.root and sg.dir.name.startswith(".upload-")
        w = sg.open("ball.npy")
        data = npy_bytes(np.zeros((4, 4, 4), np.uint8))
        for i in range(0, len(data), 7):
            w.write(data[i:i + 7])
        w.close()
        final = sg.commit("ball", {"kind": "file", "main": "ball.npy"})
    assert final == store.root / "ball" and sorted(p.name for p in final.iterdir()) == [".permweb.json", "ball.npy"]
    assert store.names() == ["ball"] and not any(p.name.startswith(".upload-") for p in store.root.iterdir())
    path, kw = store.source("ball")
    assert path == final / "ball.npy" and kw == {}


def test_staging_budget_is_shared_by_all_files_and_a_rejected_upload_leaves_nothing(store):
    with pytest.raises(TooLarge, match="4,096 bytes"):
        with store.stage() as sg:
            for i in range(3):
                sg.open(f"s{i}.dcm").write(b"x" * 1500)
    assert list(store.root.iterdir()) == []


def test_staging_refuses_bad_file_names_and_taken_names(store, tmp_path):
    with store.stage() as sg:
        for bad in ("../x", "/abs", ".permweb.json", ".hidden", "a/b"):
            with pytest.raises(StorageError, match="invalid file name"):
                sg.open(bad)
        sg.open("a.npy").write(b"1")
        with pytest.raises(StorageError, match="twice"):
            sg.open("a.npy")
        (store.root / "taken").mkdir()
        with pytest.raises(AlreadyExists):
            sg.commit("taken", {"kind": "file", "main": "a.npy"})
        outside = tmp_path / "outside"
        outside.mkdir()
        os.symlink(outside, store.root / "link")
        with pytest.raises(AlreadyExists):  # rename never follows the link
            sg.commit("link", {"kind": "file", "main": "a.npy"})
        for bad in ("../x", "/abs"):
            with pytest.raises(StorageError):
                sg.commit(bad, {})
    assert list(outside.iterdir()) == []
    assert sorted(p.name for p in store.root.iterdir()) == ["link", "taken"]


def test_source_refuses_symlinks_anywhere(store, tmp_path):
    outside = tmp_path / "outside.npy"
    outside.write_bytes(npy_bytes(np.zeros((2, 2, 2), np.uint8)))
    os.symlink(outside, store.root / "flat")  # the entry itself
    with pytest.raises(StorageError, match="symbolic link"):
        store.source("flat")
    d = store.root / "sneaky"  # a link inside a volume directory
    d.mkdir()
    os.symlink(outside, d / "v.npy")
    (d / ".permweb.json").write_text('{"kind": "file", "main": "v.npy"}')
    with pytest.raises(StorageError, match="v.npy is a symbolic link"):
        store.source("sneaky")
    s = store.root / "series"  # a DICOM series directory with one slice linked from outside
    s.mkdir()
    (s / "a.dcm").write_bytes(b"x")
    os.symlink(outside, s / "b.dcm")
    with pytest.raises(StorageError, match="symbolic link"):
        store.source("series")
    for bad in ("../outside.npy", "/etc/passwd", ".."):
        with pytest.raises(StorageError):
            store.source(bad)
    with pytest.raises(NotFound):
        store.source("nothing")
    assert "flat" not in store.names()  # a link out of the root is not even listed


def test_source_reads_meta_options_and_checks_the_main_file(store):
    d = store.root / "raw1"
    d.mkdir()
    (d / "v.raw").write_bytes(b"\0" * 8)
    (d / ".permweb.json").write_text('{"kind": "file", "main": "v.raw", "raw_shape": [2, 2, 2], "raw_dtype": "uint8", '
                                     '"raw_spacing": [1, 1, 1], "modality": "CT", "other": 1}')
    path, kw = store.source("raw1")
    assert path == d / "v.raw" and kw == {"raw_shape": [2, 2, 2], "raw_dtype": "uint8", "raw_spacing": [1, 1, 1], "modality": "CT"}
    (d / ".permweb.json").write_text('{"kind": "file", "main": "../../etc/passwd"}')
    with pytest.raises(StorageError, match="invalid main file"):
        store.source("raw1")
    (d / ".permweb.json").write_text('{"kind": "file", "main": "missing.raw"}')
    with pytest.raises(StorageError, match="missing"):
        store.source("raw1")
    (d / ".permweb.json").write_text('{"kind": "series"}')
    assert store.source("raw1") == (d, {})


def test_clean_staging_removes_only_old_leftovers(store):
    old, new = store.stage(), store.stage()
    os.utime(old.dir, (0, 0))
    assert store.clean_staging(3600) == 1
    assert not old.dir.exists() and new.dir.exists()


def test_check_read_options():
    from server.storage import check_read_options

    assert check_read_options({"raw_shape": [1, 2, 3], "raw_spacing": [1, 2.5, 3], "raw_dtype": "<u2"}) == {
        "raw_shape": [1, 2, 3], "raw_spacing": [1.0, 2.5, 3.0], "raw_dtype": "<u2"}
    for bad in ({"raw_shape": [1, 2]}, {"raw_shape": [0, 1, 1]}, {"raw_spacing": [1, 1, -1]}, {"raw_dtype": "a b"},
                {"modality": "x" * 40}, {"path": "/etc"}):
        with pytest.raises(StorageError):
            check_read_options(bad)


def test_metadata_of_the_largest_upload_fits_the_read_bound():
    """The metadata of MAX_FILES files with the longest names (client names of astral-plane
    characters, 12 bytes each as JSON) is within the size the store reads back."""
    import json

    from server import storage as st

    names = {f"p{i:05d}".ljust(64, "x"): "\U0001d538" * st.CLIENT_NAME_MAX for i in range(st.MAX_FILES)}
    meta = {"kind": "series", "main": None, "files": names, "modality": "CT", "spacing": [1.0, 1.0, 1.0]}
    assert len(json.dumps(meta, allow_nan=False)) <= st._META_MAX
