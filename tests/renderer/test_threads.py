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


def _kernel_cases():
    """(name, kernel, inputs, outputs) of every kernel that renderer.threads splits besides
    the warp: small inputs, outputs as the render stages allocate them."""
    from renderer._kernels import normals as nk
    from renderer._kernels import octree as ok
    from renderer._kernels import pps

    rng = np.random.default_rng(5)
    data = rng.integers(0, 255, (13, 9, 11, 1)).astype(np.uint8)
    vol = rng.random((7, 5, 6)).astype(np.float32)
    lut = rng.random((33, 4)).astype(np.float32)
    grad = rng.normal(size=(7, 5, 6, 3)).astype(np.float32)
    grad[1, 1, 1] = 0.0
    return [
        ("leaf_minmax", ok.leaf_minmax, (data, 4), [np.zeros((4, 3, 3, 1)), np.zeros((4, 3, 3, 1))]),
        ("encode", nk.encode, (grad, -8), [np.zeros((7, 5, 6), np.uint16)]),
        ("encode_packed", nk.encode, (grad, -8), [np.zeros((7, 5, 6), np.uint32)]),
        ("classify", pps.classify, (vol, lut, 0.0, 32.0), [np.zeros((7, 5, 6, 4), np.float32)]),
    ]


@pytest.mark.parametrize("case", _kernel_cases(), ids=lambda c: c[0])
def test_the_other_kernels_in_any_number_of_parts_give_the_whole(case):
    _, kernel, inputs, outputs = case
    whole = [o.copy() for o in outputs]
    kernel(*inputs, *whole)  # one call, all of it (part 0 of 1)
    for n in (2, 3, 7):
        got = [o.copy() for o in outputs]
        threads.run_parts(kernel, (*inputs, *got), n)
        for g, w in zip(got, whole):
            assert np.array_equal(g, w)
    # part 1 of 3 writes its own share (the middle third along the first axis) and nothing else
    one = [np.full_like(o, 7) for o in outputs]
    kernel(*inputs, *one, 1, 3)
    for g, w in zip(one, whole):
        n = len(g)
        mine = (np.arange(n) >= n // 3) & (np.arange(n) < 2 * n // 3)
        assert mine.any() and not mine.all()
        assert np.array_equal(g[mine], w[mine])
        assert np.all(g[~mine] == 7)
