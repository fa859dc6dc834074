"""`permweb render`, `permweb render-server` and `permweb serve` with --volume files and DICOM
folders (through server.volumes.load_volume): a bad volume prints the reader's message and
exits non-zero, leaving no shared-memory block behind; a good file or series works."""

from __future__ import annotations

import io
import os
import subprocess
import sys

import numpy as np
import pytest

from renderer.phantoms import sphere
from server.protocol import MsgType
from server.testing import free_port, start_render_server
from tests.server.readers.dicom_series import make_series


def permweb(*args, timeout=300, env_extra=None):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "web.cli", *args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture
def bad_files(tmp_path):
    b = io.BytesIO()
    np.save(b, sphere(16)[0])
    trunc = tmp_path / "trunc.npy"
    trunc.write_bytes(b.getvalue()[:-200])
    text = tmp_path / "notes.txt"
    text.write_text("not a volume\n")
    empty_dir = tmp_path / "empty_series"
    empty_dir.mkdir()
    return {
        str(tmp_path / "missing.npy"): "neither a built-in",
        str(trunc): "truncated .npy file",
        str(text): "unsupported or unrecognised volume format",
        str(empty_dir): "holds no DICOM files",
        "no_such_builtin": "neither a built-in",
    }


def test_render_bad_volume_prints_the_message_and_exits_2(bad_files, tmp_path):
    out = tmp_path / "x.png"
    for spec, text in bad_files.items():
        r = permweb("render", "--volume", spec, "-o", str(out))
        assert r.returncode == 2, (spec, r.stdout, r.stderr)
        assert r.stderr.startswith("permweb render: ") and text in r.stderr and "Traceback" not in r.stderr
        assert not out.exists()
    r = permweb("render", "--volume", "sphere", "-o", str(tmp_path / "no_such_dir" / "x.png"))
    assert r.returncode == 2 and "cannot write" in r.stderr


def test_render_a_dicom_folder_and_a_file(tmp_path):
    series = tmp_path / "ct_series"
    make_series(series, n=6, shape=(12, 10))
    out = tmp_path / "ct.png"
    r = permweb("render", "--volume", str(series), "--tf", "ct_bone", "--rx", "30", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_server_and_serve_refuse_a_bad_volume_at_start_up(bad_files, tmp_path):
    trunc = next(k for k, v in bad_files.items() if "truncated" in v)
    sock = str(tmp_path / "rs.sock")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    env["PERMWEB_DATA_ROOT"] = str(tmp_path / "data")
    proc = subprocess.Popen([sys.executable, "-m", "web.cli", "render-server", "--volume", "mri_head", "--volume", trunc,
                             "--socket", sock, "--workers", "1"], stderr=subprocess.PIPE, text=True, env=env)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2 and "cannot start" in err and "trunc.npy: truncated .npy file" in err
    assert "Traceback" not in err and not os.path.exists(sock)
    assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{proc.pid}-")]  # the head's block went too
    r = permweb("serve", "--volume", trunc, "--socket", sock, "--workers", "1", "--port", str(free_port()),
                env_extra={"PERMWEB_DATA_ROOT": str(tmp_path / "data")})
    assert r.returncode == 2 and "trunc.npy: truncated .npy file" in r.stderr and "render server exited" in r.stderr
    assert "Traceback" not in r.stderr


def test_render_server_loads_a_dicom_folder_and_files_given_with_volume(tmp_path):
    series = tmp_path / "ct_series"
    make_series(series, n=6, shape=(12, 10))
    npy = tmp_path / "ball.npy"
    np.save(npy, sphere(16)[0])
    rs = start_render_server(tmp_path / "rs", ["mri_head", str(series), str(npy)], workers=1)
    try:
        vols = {v["name"]: v for v in rs.call(MsgType.VOLUMES).header["volumes"]}
        assert vols["ct_series"]["shape"] == [6, 12, 10] and vols["ct_series"]["modality"] == "CT"
        assert vols["ct_series"]["origin"] == vols["ball"]["origin"] == "file" and vols["mri_head"]["origin"] == "builtin"
        m = rs.render("ct_series", {"tf": "ct_bone", "rx": 30.0})
        assert m.type == MsgType.IMAGE, m.header
    finally:
        rs.stop()
