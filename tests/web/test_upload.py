"""Uploads through the real web tier and render server (issue 5): POST /api/v1/volumes in
every supported format, the render server reading them once into shared memory and its
workers mapping the block, limits (bytes, voxels), broken files, the data root as the only
place read or written (../ names, absolute paths, symbolic links), DELETE, and uploads
surviving a restart.  Small volumes only (32^3 and less)."""

from __future__ import annotations

import gzip
import io
import os
import threading
import time
import uuid
from pathlib import Path

import httpx
import nibabel as nib
import nrrd
import numpy as np
import pytest
from PIL import Image

from renderer.image import encode
from renderer.phantoms import sphere
from renderer.pipeline import RenderParams, render
from renderer.transfer import presets_for
from renderer.volume import Volume
from server.protocol import MsgType
from server.readers import read_volume
from server.testing import READY_TIMEOUT, SLOW, running_stack, start_render_server, wait_until
from tests.server.readers.dicom_series import make_series

MAX_BYTES = 300_000
MAX_VOXELS = 40_000
ENV = {"PERMWEB_MAX_UPLOAD_BYTES": str(MAX_BYTES), "PERMWEB_MAX_VOXELS": str(MAX_VOXELS)}


@pytest.fixture(scope="module")
def up_stack(tmp_path_factory, phantom_path):
    with running_stack(tmp_path_factory.mktemp("upload"), ["mri_head", phantom_path], workers=2, queue_length=8,
                       extra_env=ENV) as s:
        yield s


def npy(a) -> bytes:
    b = io.BytesIO()
    np.save(b, a)
    return b.getvalue()


def post(web, name, files, **fields):
    """A multipart upload (always multipart, even without a file part)."""
    data = {"name": name, **fields} if name is not None else fields
    parts = [(k, (None, str(v))) for k, v in data.items()] + [("file", f) for f in files]
    return httpx.post(web.url + "/api/v1/volumes", files=parts, timeout=120)


def volumes(web) -> dict:
    r = httpx.get(web.url + "/api/v1/volumes", timeout=30)
    assert r.status_code == 200
    return {v["name"]: v for v in r.json()["volumes"]}


def delete(web, name):
    return httpx.delete(web.url + f"/api/v1/volumes/{name}", timeout=60)


def get_render(web, **q):
    return httpx.get(web.url + "/api/v1/render", params=q, timeout=300)


def shm_array(info: dict) -> np.ndarray:
    """The voxels of a loaded volume as the workers map them: its shared-memory block."""
    return np.fromfile(f"/dev/shm/{info['shm']}", dtype=np.dtype(info["dtype"])).reshape(info["shape"])


def png_pixels(png: bytes) -> np.ndarray:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(Image.open(io.BytesIO(png)))


def maps(pid: int) -> str:
    with open(f"/proc/{pid}/maps") as f:
        return f.read()


def _wait(pred, timeout=30.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.05)


def _leftovers(root: Path) -> list[str]:
    return [p.name for p in root.iterdir() if p.name.startswith(".upload-")]


# ---- upload, list, render ----------------------------------------------------------------


def test_uploaded_npy_is_listed_rendered_by_every_worker_from_one_shared_block(up_stack):
    rs, web = up_stack
    a = (sphere(28)[0] * 1000).astype(np.int16)
    r = post(web, "ball_ct", [("ball.npy", npy(a))], spacing="1,1,2", modality="CT")
    assert r.status_code == 201, r.text
    info = r.json()["volume"]
    assert r.headers["location"].endswith("/api/v1/volumes/ball_ct")
    assert info["shape"] == [28, 28, 28] and info["dtype"] == "int16" and info["spacing"] == [1.0, 1.0, 2.0]
    assert info["modality"] == "CT" and info["origin"] == "upload" and info["deletable"]
    assert info["recommended_presets"] == list(presets_for("CT"))  # the presets that apply, most specific first
    assert [p["name"] for p in info["presets"] if p["recommended"]] == list(presets_for("CT"))
    listed = volumes(web)
    assert listed["ball_ct"]["shm"] == info["shm"] and listed["mri_head"]["origin"] == "builtin"
    assert listed["ball32"]["origin"] == "file" and not listed["ball32"]["deletable"]
    assert httpx.get(web.url + "/api/v1/volumes/ball_ct", timeout=30).json()["shm"] == info["shm"]
    assert os.path.getsize(f"/dev/shm/{info['shm']}") == a.nbytes  # read once into one block
    assert np.array_equal(shm_array(info), a)  # ... holding the file's voxels

    # a new dtype (int16): one worker warms its kernels up for it, then the others map it too
    def all_hold():
        ws = rs.status()["workers"]
        return all("ball_ct" in w["volumes"] and w["pending_control"] == 0 for w in ws)
    _wait(all_hold, READY_TIMEOUT, "every worker to map it")
    q = {"volume": "ball_ct", "rx": 30, "ry": 20, "tf": "ct_bone", "size": 96}
    want = encode(render(Volume(a, (1.0, 1.0, 2.0)), RenderParams(rx=30, ry=20, tf="ct_bone")).image, "png", 96)
    pids, busy = set(), set()
    for k in range(2):  # first with both workers idle, then with one held busy by a slow head render
        resp = get_render(web, **q)
        assert resp.status_code == 200 and resp.content == want
        got = set(map(int, resp.headers["X-Worker-Pids"].split(",")))
        assert not got & busy, (got, busy)  # never queued behind the busy worker
        pids |= got
        if k == 0:
            slow = threading.Thread(target=lambda: get_render(web, volume="mri_head", **SLOW))
            slow.start()  # to the lowest-numbered idle worker, the one that rendered it just now
            _wait(lambda: sum(w["state"] == "busy" for w in rs.status()["workers"]) == 1, what="one worker busy")
            busy = {w["pid"] for w in rs.status()["workers"] if w["state"] == "busy"}
    slow.join()
    assert pids == {w["pid"] for w in rs.status()["workers"]}
    for pid in pids:  # each worker maps the parent's block (no private copy)
        assert f"/dev/shm/{info['shm']}" in maps(pid)


@pytest.mark.parametrize("fmt", ["nii.gz", "nii", "nrrd", "nhdr", "raw", "dicom"])
def test_every_format_uploads_and_renders(up_stack, tmp_path, fmt):
    rs, web = up_stack
    a = (sphere(20)[0] * 900 + 50).astype(np.uint16)
    want = a
    fields = {}
    if fmt in ("nii.gz", "nii"):
        p = tmp_path / f"v.{fmt}"
        nib.save(nib.Nifti1Image(a.transpose(2, 1, 0), np.diag([1.5, 1.2, 1.0, 1.0])), p)
        files = [(p.name, p.read_bytes())]
    elif fmt == "nrrd":
        p = tmp_path / "v.nrrd"
        nrrd.write(str(p), a, {"spacings": [1.0, 1.2, 1.5]}, index_order="C")
        files = [(p.name, p.read_bytes())]
    elif fmt == "nhdr":
        p = tmp_path / "v.nhdr"
        nrrd.write(str(p), a, {"spacings": [1.0, 1.2, 1.5]}, detached_header=True, index_order="C")
        files = [(f.name, f.read_bytes()) for f in sorted(tmp_path.iterdir())]
        assert len(files) == 2  # header + detached data
    elif fmt == "raw":
        p = tmp_path / "v.raw"
        p.write_bytes(a.astype(">u2").tobytes())
        files = [(p.name, p.read_bytes())]
        fields = {"shape": "20,20,20", "dtype": ">u2", "spacing": "1.5,1.2,1.0"}
    else:
        p = tmp_path / "series"
        want = make_series(p, n=6, shape=(12, 10))
        files = [(f.name, f.read_bytes()) for f in sorted(p.iterdir())]
    name = "v_" + fmt.replace(".", "_")
    r = post(web, name, files, **fields)
    assert r.status_code == 201, r.text
    info = r.json()["volume"]
    kw = {"raw_shape": (20, 20, 20), "raw_dtype": ">u2", "raw_spacing": (1.5, 1.2, 1.0)} if fmt == "raw" else {}
    local = read_volume(p, **kw)
    assert info["shape"] == list(local.shape) and info["spacing"] == list(local.spacing) and info["modality"] == local.modality
    assert r.json()["stored"]["kind"] == {"nhdr": "header", "dicom": "series"}.get(fmt, "file")
    if fmt == "dicom":
        assert info["modality"] == "CT" and info["recommended_presets"] == list(presets_for("CT"))
    # the voxels the workers map are the file's: the array written above (DICOM: the
    # rescaled series make_series describes), not merely what our own reader makes of it
    _wait(lambda: all(w["pending_control"] == 0 for w in rs.status()["workers"]), READY_TIMEOUT, "workers to map it")
    served = shm_array(info)
    assert served.shape == want.shape
    assert np.array_equal(served.astype(np.float64), want.astype(np.float64)), fmt
    # the image is a render of those voxels with the same parameters, pixel for pixel
    img = get_render(web, volume=name, rx=20, size=64)
    assert img.status_code == 200 and img.headers["content-type"] == "image/png"
    local = Volume(np.ascontiguousarray(want.astype(served.dtype)), tuple(info["spacing"]))
    local_png = encode(render(local, RenderParams(rx=20)).image, "png", 64)
    got_px, want_px = png_pixels(img.content), png_pixels(local_png)
    assert got_px.shape == want_px.shape and np.array_equal(got_px, want_px), fmt
    assert got_px.max() > 0  # a picture, not black
    assert delete(web, name).status_code == 204


# ---- broken files, limits ----------------------------------------------------------------


def test_bad_uploads_are_4xx_naming_the_problem_and_the_server_keeps_its_volumes(up_stack, tmp_path):
    rs, web = up_stack
    before = volumes(web)
    good = npy(sphere(16)[0])
    nii = tmp_path / "t.nii.gz"
    nib.save(nib.Nifti1Image(np.ones((16, 16, 16), np.int16), np.eye(4)), nii)
    raw_nii = gzip.decompress(nii.read_bytes())
    cases = [
        ((post(web, "trunc", [("t.npy", good[:-500])])), 422, "truncated .npy file"),
        ((post(web, "trunc_nii", [("t.nii", raw_nii[:-3000])])), 422, "t.nii"),
        ((post(web, "text", [("notes.txt", b"hello, not a volume\n" * 5)])), 422, "unsupported or unrecognised volume format"),
        ((post(web, "big", [("b.npy", npy(np.zeros((40, 40, 40), np.uint8)))])), 422, "exceeds the limit of 40,000 voxels"),
        ((post(web, "nan", [("n.npy", npy(np.full((4, 4, 4), np.nan, np.float32)))])), 422, "NaN"),
        ((post(web, "raw_nodtype", [("r.raw", b"\0" * 8)], shape="2,2,2", spacing="1,1,1")), 422, "dtype"),
        ((post(web, "raw_badshape", [("r.raw", b"\0" * 8)], shape="2,2", dtype="uint8", spacing="1,1,1")), 422, "shape"),
        ((post(web, "raw_wrongsize", [("r.raw", b"\0" * 9)], shape="2,2,2", dtype="uint8", spacing="1,1,1")), 422, "shape or dtype do not match"),
        ((post(web, "one_dicom", [("a.dcm", b"\0" * 128 + b"DICM" + b"\0" * 64)])), 422, "a.dcm"),
        ((post(web, None, [("t.npy", good)])), 422, "needs a 'name' field"),
        ((post(web, "nofile", [])), 422, "no file"),
        ((post(web, "x", [("t.npy", good)], colour="red")), 422, "unknown field 'colour'"),
        ((post(web, "mri_head", [("t.npy", good)])), 409, "already"),
        ((post(web, "ball32", [("t.npy", good)])), 409, "already"),
        ((post(web, "huge", [("h.npy", b"\x93NUMPY" + b"\0" * (MAX_BYTES + 10))])), 413, f"{MAX_BYTES:,} bytes"),
        ((httpx.post(web.url + "/api/v1/volumes", json={"name": "j"}, timeout=30)), 415, "multipart/form-data"),
    ]
    for r, code, text in cases:
        assert r.status_code == code, (text, r.text)
        body = r.json()
        msg = body.get("message") or body.get("detail")
        assert text in msg, (text, body)
        assert "Traceback" not in r.text
    assert volumes(web).keys() == before.keys()  # nothing half-added ...
    root = rs.data_root
    assert not _leftovers(root) and sorted(p.name for p in root.iterdir()) == sorted(n for n, v in before.items() if v["origin"] == "upload")
    h = get_render(web, volume="mri_head", rx=90, tf="mri_head", size=64)  # ... and the head still renders
    assert h.status_code == 200
    assert rs.status()["stats"].get("uploads_rejected", 0) >= 7  # read and refused by the helper


def test_a_name_already_uploaded_is_409_and_keeps_the_first(up_stack):
    rs, web = up_stack
    assert post(web, "twice", [("a.npy", npy(np.ones((4, 4, 4), np.uint8)))]).status_code == 201
    r = post(web, "twice", [("b.npy", npy(np.zeros((5, 5, 5), np.uint8)))])
    assert r.status_code == 409 and "already exists" in r.json()["detail"]
    assert volumes(web)["twice"]["shape"] == [4, 4, 4]
    assert delete(web, "twice").status_code == 204


# ---- nothing outside the data root -------------------------------------------------------


def test_nothing_outside_the_data_root_is_read_or_written(up_stack, tmp_path):
    rs, web = up_stack
    root = rs.data_root
    parent_before = sorted(p.name for p in root.parent.iterdir())
    abs_name = f"/tmp/permweb-abs-{uuid.uuid4().hex}.npy"
    vol = npy(np.ones((4, 4, 4), np.uint8))
    for bad in ("../escape", "/abs", "a/b", "..", ".hidden", "x" * 65):
        r = post(web, bad, [("v.npy", vol)])
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "name", r.text
    r = post(web, "escapes", [("../../escape.npy", vol), ("../x.raw", vol)])  # client file names are not paths
    assert r.status_code in (201, 422)
    r = post(web, "abs_file", [(abs_name, vol)])
    assert r.status_code == 201, r.text
    assert not os.path.exists(abs_name)
    assert sorted(p.name for p in (root / "abs_file").iterdir()) == [".permweb.json", os.path.basename(abs_name)]
    assert sorted(p.name for p in root.parent.iterdir()) == parent_before
    assert not (root.parent / "escape.npy").exists() and not (root.parent.parent / "escape.npy").exists()

    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / "secret.npy"
    target.write_bytes(vol)
    os.symlink(outside, root / "linked")  # a link in the data root pointing out of it
    r = post(web, "linked", [("v.npy", vol)])
    assert r.status_code == 409  # never written through
    assert sorted(p.name for p in outside.iterdir()) == ["secret.npy"]
    m = rs.call(MsgType.ADD_VOLUME, {"name": "linked"})  # and never read through
    assert m.type == MsgType.ERROR and "symbolic link" in m.header["message"]
    sneaky = root / "sneaky"  # a volume directory (not made by the web tier) with a link inside
    sneaky.mkdir()
    os.symlink(target, sneaky / "v.npy")
    (sneaky / ".permweb.json").write_text('{"kind": "file", "main": "v.npy"}')
    m = rs.call(MsgType.ADD_VOLUME, {"name": "sneaky"})
    assert m.type == MsgType.ERROR and "v.npy is a symbolic link" in m.header["message"]
    for bad in ("../outside", "/etc", str(target)):
        m = rs.call(MsgType.ADD_VOLUME, {"name": bad})
        assert m.type == MsgType.ERROR and m.header["code"] == "bad_name"
    assert "linked" not in volumes(web) and "sneaky" not in volumes(web)

    for path in (f"..%2F..%2F{target.name}", "..%2Foutside", "%2Fetc%2Fpasswd"):
        assert delete(web, path).status_code in (404, 405)
    r = delete(web, "linked")  # the link goes, never its target
    assert r.status_code == 204 and not os.path.lexists(root / "linked") and target.exists()
    assert sorted(p.name for p in outside.iterdir()) == ["secret.npy"]
    assert delete(web, "sneaky").status_code == 204 and target.exists()
    for n in ("abs_file", "escapes"):
        delete(web, n)


# ---- delete ------------------------------------------------------------------------------


def test_delete_removes_name_block_files_and_mappings(up_stack):
    rs, web = up_stack
    r = post(web, "gone_soon", [("g.npy", npy(sphere(16)[0]))])
    assert r.status_code == 201
    shm = r.json()["volume"]["shm"]
    pids = [w["pid"] for w in rs.status()["workers"]]
    for _ in range(4):
        assert get_render(web, volume="gone_soon", size=32).status_code == 200
    assert (rs.data_root / "gone_soon").is_dir()
    assert delete(web, "gone_soon").status_code == 204
    assert "gone_soon" not in volumes(web)
    r = get_render(web, volume="gone_soon")
    assert r.status_code == 404 and "gone_soon" in r.json()["detail"]
    assert not (rs.data_root / "gone_soon").exists() and not os.path.exists(f"/dev/shm/{shm}")
    _wait(lambda: all(f"/dev/shm/{shm}" not in maps(p) for p in pids), what="workers to unmap the block")
    assert delete(web, "gone_soon").status_code == 404
    r = delete(web, "mri_head")
    assert r.status_code == 403 and "built-in" in r.json()["detail"]
    r = delete(web, "ball32")
    assert r.status_code == 403 and "start-up" in r.json()["detail"]
    assert delete(web, "no_such_volume").status_code == 404
    assert get_render(web, volume="mri_head", size=32).status_code == 200


def _occupy_both_workers(rs, web, out: dict) -> list:
    """Start two SLOW head renders (results into out[0], out[1]) and wait until both
    workers are busy with them; returns the threads to join."""
    slow = [threading.Thread(target=lambda k=k: out.__setitem__(k, get_render(web, volume="mri_head", **SLOW, ry=k)))
            for k in range(2)]
    for t in slow:
        t.start()
    _wait(lambda: sum(w["state"] == "busy" for w in rs.status()["workers"]) == 2, what="both workers busy")
    return slow


def test_delete_fails_the_queued_requests_for_that_volume(up_stack):
    rs, web = up_stack
    assert post(web, "queued", [("q.npy", npy(sphere(16)[0]))]).status_code == 201
    rs.wait_ready()
    out: dict = {}
    slow = _occupy_both_workers(rs, web, out)
    waiting = threading.Thread(target=lambda: out.__setitem__("q", get_render(web, volume="queued")))
    waiting.start()
    _wait(lambda: rs.status()["queue"]["waiting"] == 1, what="the request to queue")
    assert delete(web, "queued").status_code == 204
    waiting.join()
    assert out["q"].status_code == 404 and "was deleted" in out["q"].json()["detail"]
    for t in slow:
        t.join()
    assert out[0].status_code == out[1].status_code == 200


def test_deleting_a_fresh_upload_before_busy_workers_map_it_kills_no_worker(up_stack):
    """Issue 10, defect 5: both workers are rendering, so the ADD_VOLUME of an upload waits
    on their channels; the DELETE unlinks the block before they read it.  A worker that
    then finds the block gone treats it as the deleted volume it is: none is replaced, the
    renders of the other volume in flight are answered, and serving goes on."""
    rs, web = up_stack
    st = rs.wait_ready()
    pids, crashed = {w["pid"] for w in st["workers"]}, st["stats"].get("crashed", 0)
    for i in range(3):
        out: dict = {}
        slow = _occupy_both_workers(rs, web, out)
        assert post(web, f"fleeting{i}", [("f.npy", npy(sphere(16)[0]))]).status_code == 201
        assert {w["pending_control"] for w in rs.status()["workers"]} == {1}  # the ADD has not reached them
        assert delete(web, f"fleeting{i}").status_code == 204
        for t in slow:
            t.join()
        assert out[0].status_code == out[1].status_code == 200
        _wait(lambda: all(w["pending_control"] == 0 for w in rs.status()["workers"]), what="ADD and DROP answered")
    st = rs.status()
    assert {w["pid"] for w in st["workers"]} == pids and st["stats"].get("crashed", 0) == crashed
    assert "could not map volume" not in rs.log_path.read_text()
    assert get_render(web, volume="ball32", size=32).status_code == 200


# ---- workers forked later, restarts ------------------------------------------------------


def test_replaced_workers_inherit_uploaded_volumes(up_stack):
    rs, web = up_stack
    r = post(web, "inherit", [("i.npy", npy(sphere(16)[0]))])
    assert r.status_code == 201
    shm = r.json()["volume"]["shm"]
    old = {w["pid"] for w in rs.wait_ready()["workers"]}
    for pid in old:
        os.kill(pid, 9)
    st = rs.wait_ready(exclude_pids=old)
    new = {w["pid"] for w in st["workers"]} - old
    assert len(new) == 2
    for pid in new:
        assert f"/dev/shm/{shm}" in maps(pid)  # inherited at fork, not sent
    r = get_render(web, volume="inherit", size=32)
    assert r.status_code == 200 and int(r.headers["X-Worker-Pids"]) in new
    assert delete(web, "inherit").status_code == 204


def test_stored_uploads_are_loaded_again_at_start_up_and_broken_ones_skipped(up_stack, tmp_path):
    rs, web = up_stack
    assert post(web, "keep", [("k.npy", npy(sphere(12)[0]))], modality="MRI").status_code == 201
    root = rs.data_root
    broken = root / "broken"
    broken.mkdir()
    (broken / "b.npy").write_bytes(npy(sphere(12)[0])[:-100])
    (broken / ".permweb.json").write_text('{"kind": "file", "main": "b.npy"}')
    os.symlink(tmp_path, root / "outlink")
    second = start_render_server(tmp_path / "second", ["mri_head"], workers=1,
                                 extra_env={**ENV, "PERMWEB_DATA_ROOT": str(root)})
    try:
        vols = {v["name"]: v for v in second.call(MsgType.VOLUMES).header["volumes"]}
        assert vols["keep"]["origin"] == "upload" and vols["keep"]["modality"] == "MRI"
        assert "broken" not in vols and "outlink" not in vols
        assert "stored volume broken not loaded" in second.log() and "truncated" in second.log()
        assert second.render("keep", {"rx": 10.0}).type == MsgType.IMAGE
    finally:
        second.stop()
    os.unlink(root / "outlink")
    assert delete(web, "broken").status_code == 204  # stored but not loaded: the files still go
    assert delete(web, "keep").status_code == 204


def test_the_render_server_keeps_answering_while_a_series_is_read(up_stack):
    rs, web = up_stack
    d = rs.data_root / "long_series"  # placed directly (bigger than the test's upload limit)
    make_series(d, n=150, shape=(16, 16))
    result: dict = {}
    t = threading.Thread(target=lambda: result.setdefault("m", rs.call(MsgType.ADD_VOLUME, {"name": "long_series"})))
    t0 = time.perf_counter()
    t.start()
    answered = 0
    while t.is_alive():  # a blocked event loop would answer the first STATUS only after the read
        assert rs.status()["pid"]
        answered += 1
        time.sleep(0.01)
    t.join()
    m = result["m"]
    assert m.type == MsgType.VOLUME_ADDED and m.header["volume"]["shape"] == [150, 16, 16], m.header
    assert answered >= 3, (answered, time.perf_counter() - t0)  # STATUS was served while the helper read
    assert delete(web, "long_series").status_code == 204
