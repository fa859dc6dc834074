"""server/shm.py: a render server killed with SIGKILL together with its resource tracker
leaves its shared-memory blocks behind; the next start reclaims blocks whose owner is
dead and never touches a live process's blocks (issue 10)."""

from __future__ import annotations

import os
import signal
from multiprocessing import shared_memory

from server.testing import start_render_server, wait_until


def _blocks(pid: int) -> list[str]:
    return sorted(f for f in os.listdir("/dev/shm") if f.startswith(f"permweb-{pid}-"))


def test_sigkilled_render_servers_blocks_are_reclaimed_live_ones_kept(tmp_path, phantom_path):
    live = shared_memory.SharedMemory(name=f"permweb-{os.getpid()}-97", create=True, size=64)  # a live owner's block
    try:
        rs = start_render_server(tmp_path / "a", ["mri_head", phantom_path], workers=1)
        st = rs.status(memory=True)
        pid, procs = st["pid"], st["memory"]["processes"]
        assert len(_blocks(pid)) == 2
        os.kill(procs["resource_tracker"]["pid"], signal.SIGKILL)  # nobody left to clean up ...
        rs.proc.send_signal(signal.SIGKILL)
        rs.proc.wait()
        wait_until(lambda: not os.path.exists(f"/proc/{procs['worker1']['pid']}/stat") or
                   open(f"/proc/{procs['worker1']['pid']}/stat").read().rsplit(")", 1)[1].split()[0] == "Z", 30, "the worker to go")
        assert len(_blocks(pid)) == 2  # ... so the blocks stay
        other = start_render_server(tmp_path / "b", ["mri_head"], workers=1)  # the next start reclaims them
        try:
            assert _blocks(pid) == [] and "reclaimed" in other.log()
            assert _blocks(os.getpid()) == [live.name.lstrip("/")] and len(_blocks(other.status()["pid"])) == 1
        finally:
            other.stop()
    finally:
        live.close()
        live.unlink()
