"""Helpers to run the real render server (and web tier) as child processes, for the tests
and for measurements.  Nothing here is mocked: it is `python -m server` and uvicorn."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .protocol import Address, Message, MsgType, ProtocolError, request

#: How long a test waits for the workers' warm-up: a kernel whose numba cache is stale
#: (the renderer was edited) compiles first, which takes tens of seconds per kernel.
READY_TIMEOUT = float(os.environ.get("PERMWEB_TEST_READY_TIMEOUT", "900"))


#: A head render that takes seconds in one worker, whatever the kernel skips: 4x finer
#: sampling, no early termination, no leaps, exact normals (the head: about 90 M samples).
#: What the tests use to keep workers busy.
SLOW = {"rx": 30.0, "sampling": 4.0, "shading": True, "tf": "mri_head", "ert": 1.0, "octree": "off", "normals": "exact"}


def wait_until(pred, timeout: float = 60.0, what: str = "condition", interval: float = 0.02):
    """``pred()``'s first true value, polled every ``interval`` s; AssertionError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f"timed out waiting for {what}")


def _terminate(proc: subprocess.Popen) -> None:
    """SIGTERM, 15 s grace, then SIGKILL."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RenderServerProcess:
    proc: subprocess.Popen
    socket_path: str
    log_path: Path
    workers: int
    env: dict = field(default_factory=dict)

    @property
    def address(self) -> Address:
        return Address(path=self.socket_path)

    def call(self, mtype: MsgType, header: dict | None = None, timeout: float = 120.0) -> Message:
        return request(self.address, mtype, header or {}, timeout)

    def status(self, memory: bool = False) -> dict:
        return self.call(MsgType.STATUS, {"memory": memory}, 10.0).header

    @property
    def data_root(self) -> Path:
        return Path(self.env["PERMWEB_DATA_ROOT"])

    def render(self, volume: str, params: dict | None = None, fmt: str = "png", size: int | None = None,
               timeout: float = 300.0) -> Message:
        return self.call(MsgType.RENDER, {"volume": volume, "params": params or {}, "format": fmt, "size": size}, timeout)

    def wait_ready(self, n: int | None = None, timeout: float = READY_TIMEOUT, exclude_pids=()) -> dict:
        """Until ``n`` workers (default: all) are ready (and none of ``exclude_pids``)."""
        n = self.workers if n is None else n
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"render server exited ({self.proc.returncode}):\n{self.log()}")
            try:
                last = self.status()
            except (OSError, ProtocolError):
                time.sleep(0.1)
                continue
            ready = [w for w in last["workers"] if w["state"] in ("idle", "busy") and w["pid"] not in exclude_pids]
            if len(ready) >= n:
                return last
            time.sleep(0.1)
        raise TimeoutError(f"render server not ready after {timeout:g} s: {last}\n{self.log()}")

    def log(self) -> str:
        try:
            return self.log_path.read_text()[-4000:]
        except OSError:
            return ""

    def stop(self) -> None:
        _terminate(self.proc)


def start_render_server(tmp: Path, volumes: list[str], workers: int = 2, queue_length: int = 4,
                        extra_env: dict | None = None, tcp: str | None = None, wait: bool = True,
                        extra_args: list[str] | None = None) -> RenderServerProcess:
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    sock = str(tmp / "render.sock")
    log_path = tmp / "render-server.log"
    cmd = [sys.executable, "-m", "server", "--socket", sock, "--workers", str(workers), "--queue-length", str(queue_length)]
    for v in volumes:
        cmd += ["--volume", v]
    if tcp:
        cmd += ["--render-tcp", tcp]
    cmd += list(extra_args or [])
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    env.update(extra_env or {})
    env.setdefault("PERMWEB_DATA_ROOT", str(tmp / "data"))  # never the user's own data root
    with open(log_path, "wb") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, env=env)
    rs = RenderServerProcess(proc, sock, log_path, workers, env)
    if wait:
        try:
            rs.wait_ready()
        except BaseException:
            rs.stop()
            raise
    return rs


@dataclass
class WebProcess:
    proc: subprocess.Popen
    port: int
    log_path: Path

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def stop(self) -> None:
        _terminate(self.proc)

    def log(self) -> str:
        try:
            return self.log_path.read_text()[-4000:]
        except OSError:
            return ""


def start_web(tmp: Path, socket_path: str, port: int | None = None, extra_env: dict | None = None,
              timeout: float = 60.0) -> WebProcess:
    """``permweb web`` (uvicorn) on a free loopback port, talking to ``socket_path``."""
    import urllib.request

    port = port or free_port()
    log_path = Path(tmp) / f"web-{port}.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PERMWEB_")}
    env.update(extra_env or {})
    env.setdefault("PERMWEB_DATA_ROOT", str(Path(tmp) / "data"))  # the render server's default in start_render_server
    cmd = [sys.executable, "-m", "web.cli", "web", "--host", "127.0.0.1", "--port", str(port), "--socket", socket_path,
           "--log-level", "warning"]
    with open(log_path, "wb") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, env=env)
    web = WebProcess(proc, port, log_path)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"web tier exited ({proc.returncode}):\n{web.log()}")
        try:
            with urllib.request.urlopen(f"{web.url}/health", timeout=2) as r:
                if r.status == 200:
                    return web
        except OSError:
            time.sleep(0.1)
    web.stop()
    raise TimeoutError(f"web tier did not come up on {web.url}:\n{web.log()}")


@contextlib.contextmanager
def running_stack(tmp: Path, volumes: list[str], workers: int = 2, queue_length: int = 4,
                  extra_env: dict | None = None):
    """Render server + web tier for a test; both stopped on exit, whatever happened."""
    rs = start_render_server(tmp, volumes, workers=workers, queue_length=queue_length, extra_env=extra_env)
    try:
        web = start_web(tmp, rs.socket_path, extra_env=extra_env)
    except BaseException:
        rs.stop()
        raise
    try:
        yield rs, web
    finally:
        web.stop()
        rs.stop()
