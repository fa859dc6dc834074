"""``permweb serve`` (render server + web tier), ``permweb web`` (web tier only) and
``permweb status`` (ask the render server; the docker-compose health check).

``serve`` starts the render server as a child process (a fresh interpreter, spawned by
multiprocessing and handed the same Settings object), waits until its socket answers, then runs uvicorn in this process; when uvicorn
stops (Ctrl-C, SIGTERM) the render server is stopped too (it lets the frames in flight
finish, stops its workers and unlinks its shared memory); exit code 0.  Two processes rather than one
because the render server forks workers and must not carry uvicorn's event loop, sockets
and threads into them.  The web tier does not wait for the workers' JIT warm-up: renders
queue until a worker is ready, and /health/render tells when that is.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import time

from server.config import Settings
from server.protocol import Address, MsgType, ProtocolError, request

log = logging.getLogger("permweb.serve")


def start_render_server(s: Settings, log_level: str = "info"):
    """The render server in a process of its own, handed ``s`` itself (multiprocessing with
    the spawn method: a fresh interpreter, so nothing of this process - uvicorn's loop,
    sockets, threads - reaches the workers it forks)."""
    import multiprocessing

    from server.cli import run_process

    proc = multiprocessing.get_context("spawn").Process(target=run_process, args=(s, log_level.upper()),
                                                        name="permweb-render-server")
    proc.start()
    return proc


def probe(address: Address, timeout: float = 2.0) -> dict | None:
    """The render server's STATUS, or None if it does not answer."""
    try:
        m = request(address, MsgType.STATUS, {}, timeout=timeout)
    except (OSError, ProtocolError):
        return None
    return m.header if m.type == MsgType.STATUS_REPLY else None


def wait_listening(address: Address, proc=None, timeout: float = 120.0) -> dict:
    """The first STATUS of the render server at ``address``; RuntimeError if ``proc`` (a
    multiprocessing.Process) exits first or nothing answers within ``timeout`` s.  With
    ``proc``, only an answer from that process counts (not another instance's)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.exitcode is not None:
            raise RuntimeError(f"render server exited with code {proc.exitcode} during start-up")
        st = probe(address)
        if st is not None and (proc is None or st.get("pid") == proc.pid):
            return st
        time.sleep(0.1)
    raise RuntimeError(f"render server did not answer on {address} within {timeout:g} s")


def run_web(s: Settings, log_level: str = "info") -> None:
    import uvicorn

    from web.main import create_app

    if s.host not in ("127.0.0.1", "::1", "localhost"):
        log.warning("web tier binds %s, not loopback: it is reachable from other machines", s.host)
    access = logging.getLogger("permweb.access")  # one JSON line per request (web/observability.py), whatever the level
    if not access.handlers:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(message)s"))
        access.addHandler(h)
        access.setLevel(logging.INFO)
        access.propagate = False
    config = uvicorn.Config(create_app(s), host=s.host, port=s.port, log_level=log_level.lower(),
                            timeout_graceful_shutdown=5, access_log=False, loop=s.event_loop)
    previous = signal.signal(signal.SIGTERM, _terminated)  # uvicorn re-raises the signal after its shutdown
    try:
        uvicorn.Server(config).run()
    except (KeyboardInterrupt, Terminated):  # Ctrl-C / SIGTERM, after uvicorn's graceful shutdown
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)


class Terminated(Exception):
    """SIGTERM arrived (systemd, docker stop, kill): unwind so the render server is stopped too."""


def _terminated(signum, frame):
    raise Terminated()


def serve(s: Settings, log_level: str = "info") -> int:
    """Render server + web tier; SIGTERM or SIGINT stops both (exit 0).  Exit 2 when another
    render server already answers on this instance's address, or start-up fails."""
    address = Address.parse(s.render_address)
    other = probe(address)
    if other is not None:
        print(f"permweb serve: another render server (pid {other.get('pid')}) is already listening on {address}; "
              f"stop it, or give this instance its own --socket (PERMWEB_SOCKET)", file=sys.stderr)
        return 2
    previous = signal.signal(signal.SIGTERM, _terminated)  # from here on the render server must be stopped
    proc = None
    try:
        proc = start_render_server(s, log_level)
        try:
            wait_listening(address, proc)
        except RuntimeError as e:
            print(f"permweb serve: {e}", file=sys.stderr)
            return 2
        print(f"permweb serve: render server pid {proc.pid} on {s.render_address}; "
              f"web tier on http://{s.host}:{s.port}/", file=sys.stderr, flush=True)
        run_web(s, log_level)
        return 0
    except (KeyboardInterrupt, Terminated):
        return 0
    finally:
        try:
            if proc is not None:
                stop_process(proc)
        finally:
            signal.signal(signal.SIGTERM, previous)


def stop_process(proc, timeout: float = 20.0) -> None:
    """SIGTERM, ``timeout`` s grace, then SIGKILL (``proc``: a multiprocessing.Process)."""
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout)
        if proc.is_alive():
            proc.kill()
    proc.join()


def status(address: Address, memory: bool = False, as_json: bool = False) -> int:
    """Exit 0 when at least one worker is warmed up, 1 while starting, 2 if unreachable."""
    try:
        m = request(address, MsgType.STATUS, {"memory": memory}, timeout=10.0)
    except (OSError, ProtocolError) as e:
        print(f"permweb status: render server at {address} unreachable: {e}", file=sys.stderr)
        return 2
    st = m.header
    if as_json:
        print(json.dumps(st, indent=2))
    else:
        print(f"render server pid {st['pid']} on {', '.join(st['addresses'])}: {st['ready']}/{st['configured_workers']} "
              f"workers ready, queue {st['queue']['waiting']}/{st['queue']['capacity']}, volumes {', '.join(st['volumes'])}")
        for w in st["workers"]:
            print(f"  worker {w['id']} pid {w['pid']} {w['state']}, {w['jobs']} jobs, warm-up {w['warmup_ms']} ms")
        if memory and "memory" in st:
            mem = st["memory"]
            for label, r in mem["processes"].items():
                print(f"  {label:16s} pid {r['pid']:>7}  RSS {r['rss'] / 2**20:7.1f} MiB  PSS {r['pss'] / 2**20:7.1f} MiB"
                      f"  shm mapped {r['shm_rss'] / 2**20:5.1f} MiB")
            print(f"  total            RSS {mem['total_rss'] / 2**20:.1f} MiB, PSS {mem['total_pss'] / 2**20:.1f} MiB")
    return 0 if st.get("ready", 0) > 0 else 1
