"""renderer.threads: every part runs exactly once, concurrently, errors reach the caller,
a forked process gets its own pool; and a frame split into any number of parts is the same
frame, bit for bit."""

from __future__ import annotations

import multiprocessing
import threading

import numba
import numpy as np
import pytest

from renderer import threads
from renderer.params import RenderParams
from renderer.phantoms import shepp_logan
from renderer.pipeline import render
from renderer.volume import Volume


def test_every_part_runs_once_with_its_index():
    seen, lock = [], threading.Lock()

    def kernel(tag, part, nparts):
        with lock:
            seen.append((tag, part, nparts))

    for n in (1, 2, 3, 5):
        seen.clear()
        threads.run_parts(kernel, ("x",), n)
        assert sorted(seen) == [("x", p, n) for p in range(n)]


def test_parts_run_at_the_same_time():
    started = threading.Barrier(3, timeout=30)  # each part waits until all three have started

    def kernel(part, nparts):
        started.wait()

    threads.run_parts(kernel, (), 3)  # a BrokenBarrierError here if they ran one after another


def test_an_error_in_a_helper_part_reaches_the_caller():
    def kernel(part, nparts):
        if part == 1:
            raise ValueError("part 1 failed")

    with pytest.raises(ValueError, match="part 1 failed"):
        threads.run_parts(kernel, (), 2)


def _parts_in_child(_):
    out = []
    threads.run_parts(lambda part, nparts: out.append(part), (), 2)
    return sorted(out)


def test_a_forked_process_runs_parts_on_its_own_pool():
    threads.run_parts(lambda part, nparts: None, (), 2)  # the parent's pool exists
    with multiprocessing.get_context("fork").Pool(1) as pool:
        assert pool.map(_parts_in_child, [0], chunksize=1) == [[0, 1]]


@pytest.mark.parametrize("params", [RenderParams(30, 20, 10, tf="grey", shading=True),
                                    RenderParams(30, 20, 10, mode="mip")], ids=["composite", "mip"])
def test_any_number_of_parts_renders_the_same_frame(params, monkeypatch):
    vol = Volume(np.rint(shepp_logan(48) * 255).astype(np.uint8))
    images = {}
    for n in (1, 2, 3, 7):
        monkeypatch.setattr(numba, "get_num_threads", lambda n=n: n)
        res = render(vol, params)
        images[n] = (res.image.copy(), res.samples, res.visited)
    for n in (2, 3, 7):
        assert np.array_equal(images[n][0], images[1][0])
        assert images[n][1:] == images[1][1:]
