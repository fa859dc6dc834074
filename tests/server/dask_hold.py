"""Test helper: hold one Dask worker's only thread, so a frame's brick task pinned to it
queues behind and the frame cannot end before the test acts (kills the worker, widens the
bricks).  Deterministic where a sleep or a deadline would race."""

from __future__ import annotations

import uuid


def hold_worker(client, victim: str):
    """Start a task on ``victim`` that waits on a distributed.Event; returns once it runs.
    Returns (blocker future, gate Event): ``gate.set()`` releases it."""
    from distributed import Event

    def hold(gate_name, started_name):  # local, so it is pickled by value (workers lack tests/)
        from distributed import Event

        Event(started_name).set()
        Event(gate_name).wait(120)

    tag = uuid.uuid4().hex[:8]
    gate, started = Event(f"gate-{tag}", client=client), Event(f"started-{tag}", client=client)
    blocker = client.submit(hold, gate.name, started.name, workers=[victim], allow_other_workers=False, pure=False)
    assert started.wait(30), "the blocking task did not start on the victim"
    return blocker, gate


def wait_for_brick_task(client, worker: str, what: str, timeout: float = 30.0) -> None:
    """Return once the scheduler shows a frame's brick task (key ``permweb-render-*``)
    processing on ``worker``, i.e. queued behind the held thread; fail naming ``what``."""
    import time

    deadline = time.monotonic() + timeout
    while not any(str(k).startswith("permweb-render-") for k in client.processing([worker]).get(worker, ())):
        assert time.monotonic() < deadline, f"{what} never reached the held worker"
        time.sleep(0.01)
