"""`permweb serve` as a real process tree (issue 10, defects 1-3): SIGTERM and SIGINT stop
both tiers (the request in flight is answered, no process, socket or shared-memory block
is left, exit 0); a second instance on a taken socket refuses to start and leaves nothing
running; ``--volume`` adds to the built-in head."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest

from server.protocol import Address, MsgType, request
from server.testing import READY_TIMEOUT, free_port, wait_until


def _env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    env["PERMWEB_DATA_ROOT"] = str(tmp / "data")
    return env


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its parent counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


class Serve:
    def __init__(self, tmp: Path, *args: str):
        self.sock, self.port = str(tmp / "render.sock"), free_port()
        self.log = tmp / f"serve-{self.port}.log"
        cmd = [sys.executable, "-m", "web.cli", "serve", "--socket", self.sock, "--port", str(self.port), "--workers", "2",
               "--log-level", "warning", *args]
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=_env(tmp))
        self.url = f"http://127.0.0.1:{self.port}"

    def wait_ready(self) -> dict:
        def ready():
            assert self.proc.poll() is None, self.log.read_text()
            try:
                r = httpx.get(self.url + "/health/render", timeout=5)
            except httpx.HTTPError:
                return None
            return r.json() if r.status_code == 200 and r.json()["ready"] == 2 else None
        return wait_until(ready, READY_TIMEOUT, "permweb serve to be ready", interval=0.2)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_both_tiers_answers_in_flight_and_leaves_nothing(tmp_path, phantom_path, sig):
    s = Serve(tmp_path, "--volume", phantom_path)
    try:
        st = s.wait_ready()
        rs_pid, workers = st["pid"], [w["pid"] for w in st["workers"]]
        blocks = [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{rs_pid}-")]
        assert len(blocks) == 2  # defect 3: --volume adds to the built-in head
        assert [v["name"] for v in httpx.get(s.url + "/api/v1/volumes", timeout=30).json()["volumes"]] == ["mri_head", "ball32"]
        out = {}
        t = threading.Thread(target=lambda: out.setdefault("r", httpx.get(
            s.url + "/api/v1/render", params={"volume": "mri_head", "shading": True, "tf": "mri_head", "sampling": 2},
            timeout=120)))
        t.start()
        wait_until(lambda: any(w["state"] == "busy" for w in request(Address(path=s.sock), MsgType.STATUS, {}, 10)
                               .header["workers"]), 60, "a worker to be busy")
        s.proc.send_signal(sig)
        assert s.proc.wait(60) == 0, s.log.read_text()
        t.join(60)
        assert out["r"].status_code == 200 and out["r"].content[:4] == b"\x89PNG"  # in flight: finished
        wait_until(lambda: not any(map(_alive, [rs_pid, *workers])), 20, "render server and workers to exit")
        assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{rs_pid}-")]
        assert not os.path.exists(s.sock)
        assert "Traceback" not in s.log.read_text()
    finally:
        s.stop()


def test_second_instance_on_a_taken_socket_refuses_and_leaves_nothing_running(tmp_path):
    first = Serve(tmp_path)
    try:
        st = first.wait_ready()
        env = _env(tmp_path)
        r = subprocess.run([sys.executable, "-m", "web.cli", "serve", "--socket", first.sock, "--port", str(free_port()),
                            "--workers", "1"], capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 2 and "already listening" in r.stderr and str(st["pid"]) in r.stderr, r.stderr
        # the render server alone: refused before it forks a worker or maps a volume
        rs = subprocess.Popen([sys.executable, "-m", "server", "--socket", first.sock, "--workers", "1"],
                              stderr=subprocess.PIPE, text=True, env=env)
        _, err = rs.communicate(timeout=300)
        assert rs.returncode == 2 and "another render server is already listening" in err and "Traceback" not in err
        assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{rs.pid}-")]
        assert not [p for p in os.listdir("/proc") if p.isdigit() and _ppid(int(p)) == rs.pid]
        # the first instance is untouched
        now = request(Address(path=first.sock), MsgType.STATUS, {}, 10).header
        assert now["pid"] == st["pid"] and now["stats"].get("spawned") == st["stats"].get("spawned")
        assert httpx.get(first.url + "/api/v1/render", params={"volume": "mri_head", "size": 32}, timeout=120).status_code == 200
    finally:
        first.proc.send_signal(signal.SIGTERM)
        assert first.proc.wait(60) == 0


def _ppid(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def test_no_default_volumes_serves_only_the_given_ones(tmp_path, phantom_path):
    from server.cli import add_server_options, settings_from_args
    import argparse

    ap = argparse.ArgumentParser()
    add_server_options(ap)
    assert settings_from_args(ap.parse_args(["--volume", phantom_path])).volumes == ["mri_head", phantom_path]
    assert settings_from_args(ap.parse_args(["--volume", "mri_head", "--volume", phantom_path])).volumes == ["mri_head", phantom_path]
    assert settings_from_args(ap.parse_args(["--no-default-volumes", "--volume", phantom_path])).volumes == [phantom_path]
    assert settings_from_args(ap.parse_args([])).volumes == ["mri_head"]
