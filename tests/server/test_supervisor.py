"""server.supervisor without processes: a volume of a dtype the workers have not warmed up
for goes to one worker (the pioneer) first, the others get it when the pioneer answers or
dies, and the scheduler sends its requests only to workers that hold it.

The workers here are channels only (a StreamReader the test feeds, a writer that records
what the supervisor sends); the pids are not children of the test, so reaping finds none.
"""

from __future__ import annotations

import asyncio
import collections

from server.calibrations import Calibrations
from server.config import Settings
from server.protocol import MsgType, decode, frames
from server.scheduler import Request, Scheduler
from server.supervisor import Supervisor, Worker

NOT_A_CHILD = 2**22 + 11  # os.waitpid: ChildProcessError, as for a reaped worker


class _Writer:
    def __init__(self):
        self.sent = []

    def writelines(self, bufs):
        self.sent.append(decode(b"".join(bytes(b) for b in bufs)))

    def close(self):
        pass

    def added(self):
        return [m.header["name"] for m in self.sent if m.type == MsgType.ADD_VOLUME]


class _SV:
    def __init__(self, name, dtype, shm):
        self.name, self.dtype, self.shm = name, dtype, type("Shm", (), {"name": shm})()

    def descriptor(self):
        return {"name": self.name, "shm": self.shm.name, "dtype": self.dtype}


class _Store:
    def __init__(self, *svs):
        self.volumes = {sv.name: sv for sv in svs}

    def __contains__(self, name):
        return name in self.volumes


class _Pump:
    def __init__(self):
        self.calls = 0

    def pump(self):
        self.calls += 1


def _supervisor(store, n=2, warmup=True):
    sup = Supervisor(Settings(workers=n, warmup=warmup), store, collections.Counter(), cores=2, spawn_task=None)
    sup.scheduler = _Pump()
    sup.warmed = {sv.dtype for sv in store.volumes.values()}
    for wid in range(1, n + 1):
        w = Worker(wid, NOT_A_CHILD + wid, None, _Writer(), state="idle", volumes=set(store.volumes))
        sup.workers[wid] = w
    return sup


def _register(sup, name, dtype, shm):
    sv = _SV(name, dtype, shm)
    sup.store.volumes[name] = sv
    sup.add_volume(sv.descriptor())
    return sv


def _answer(sup, w, mtype, header):
    """The worker ``w`` sends one message, then its channel ends (the supervisor is closing,
    so the dead worker is not replaced by a real fork)."""

    async def run():
        sup.closing = True
        w.reader = asyncio.StreamReader()
        for buf in frames(mtype, header):
            w.reader.feed_data(bytes(buf))
        w.reader.feed_eof()
        await sup._worker_loop(w)

    asyncio.run(run())


def test_a_known_dtype_goes_to_every_worker_at_once():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")))
    _register(sup, "head2", "|u1", "b2")
    assert [w.writer.added() for w in sup.workers.values()] == [["head2"], ["head2"]]
    assert all("head2" in w.volumes and w.control == 1 for w in sup.workers.values())


def test_a_new_dtype_goes_to_one_pioneer_and_to_the_others_when_it_answers():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")), n=3)
    w1, w2, w3 = sup.workers.values()
    w1.state = "busy"  # the pioneer is an idle worker: the busy one would delay the warm-up
    _register(sup, "ct", "<i2", "b2")
    assert [w.writer.added() for w in (w1, w2, w3)] == [[], ["ct"], []]
    assert "ct" in w2.volumes and "ct" not in w1.volumes and "ct" not in w3.volumes
    assert "<i2" not in sup.warmed

    _answer(sup, w2, MsgType.VOLUME_ADDED, {"name": "ct", "ms": 1.0, "warmup_ms": 900.0})
    assert w1.writer.added() == ["ct"] and w3.writer.added() == ["ct"]  # now from numba's cache
    assert "<i2" in sup.warmed
    _register(sup, "ct2", "<i2", "b3")  # the dtype is warm now: everyone at once
    assert w1.writer.added() == ["ct", "ct2"] and w3.writer.added() == ["ct", "ct2"]


def test_the_pioneer_dying_releases_the_volume_to_the_others():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")))
    w1, w2 = sup.workers.values()
    _register(sup, "ct", "<i2", "b2")
    assert w1.writer.added() == ["ct"] and w2.writer.added() == []
    _answer(sup, w1, MsgType.VOLUME_ADDED, {"name": "other"})  # not its answer for ct; then EOF: it died
    assert w2.writer.added() == ["ct"] and 1 not in sup.workers


def _shms(w):
    return [m.header["shm"] for m in w.writer.sent if m.type == MsgType.ADD_VOLUME]


def test_a_volume_dropped_while_its_pioneer_warms_up_reaches_no_other_worker():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")), n=3)
    w1, w2, w3 = sup.workers.values()
    _register(sup, "ct", "<i2", "b2")
    del sup.store.volumes["ct"]
    sup.broadcast(MsgType.DROP_VOLUME, {"name": "ct"})
    _register(sup, "ct", "<i2", "b3")  # the same name again, another block: w1 has more pending, w2 goes first
    assert (_shms(w1), _shms(w2), _shms(w3)) == (["b2"], ["b3"], [])
    _answer(sup, w1, MsgType.VOLUME_ADDED, {"name": "ct", "shm": "b2"})  # the first upload's late answer, then w1 ends
    assert _shms(w3) == []  # neither the answer nor w1's end released anything
    _answer(sup, w2, MsgType.VOLUME_ADDED, {"name": "ct", "shm": "b3"})
    assert _shms(w3) == ["b3"]


def test_an_answer_for_an_older_block_of_the_name_does_not_release_the_new_one():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")))
    w1, w2 = sup.workers.values()
    _register(sup, "ct", "<i2", "b2")
    sup._release(w1, "ct", "b0")
    assert _shms(w2) == [] and sup._pioneers["ct"][0] == 1
    sup._release(w1, "ct", "b2")
    assert _shms(w2) == ["b2"] and not sup._pioneers


def test_without_warm_up_every_worker_gets_it_at_once():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")), warmup=False)
    _register(sup, "ct", "<i2", "b2")
    assert [w.writer.added() for w in sup.workers.values()] == [["ct"], ["ct"]]


def test_requests_wait_for_a_worker_that_holds_their_volume_and_others_pass_them():
    sup = _supervisor(_Store(_SV("head", "|u1", "b1")))
    w1, w2 = sup.workers.values()
    _register(sup, "ct", "<i2", "b2")  # w1 warms up for it; w2 does not hold it yet
    sched = Scheduler(Settings(), sup.store, collections.Counter(), sup, Calibrations(1, 1), cores=2)

    def req(volume):
        return Request(id=1, header={"volume": volume}, reader=None, future=None)

    ct, head = req("ct"), req("head")
    sched.queue.extend([ct, head])
    w1.control = 0  # as if it had answered, but w2 not released: only w1 holds ct
    assert sched._next_request([w2]) == (head, [w2])  # ct passed over: w2 cannot take it
    assert sched._next_request([w1, w2]) == (ct, [w1])
    sched.queue.clear()
    sched.queue.append(ct)
    assert sched._next_request([w2]) is None
