"""The warp kernel's row claims (renderer._kernels.rows): every row once, by whichever part
asks first, and the same frame however the rows were shared out."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from renderer import threads
from renderer._kernels.rows import claim


@njit(nogil=True)
def _claim_all(counter, n, seen, part, nparts):
    """Claim numbers until ``n`` is reached, counting each one claimed in ``seen``."""
    k = claim(counter)
    while k < n:
        seen[part, k] += 1
        k = claim(counter)


@pytest.mark.parametrize("nparts", [1, 2, 3, 7])
def test_concurrent_claims_hand_out_every_number_once(nparts):
    n = 200_000
    counter = np.zeros(1, np.int64)
    seen = np.zeros((nparts, n), np.int64)
    threads.run_parts(_claim_all, (counter, n, seen), nparts)
    assert (seen.sum(0) == 1).all()  # each number claimed by exactly one part, once
    assert counter[0] == n + nparts  # each part's last claim was past the end


@njit
def _claim3(counter):
    return claim(counter), claim(counter), claim(counter)


@pytest.mark.nojit
def test_claim_returns_the_count_before_it():
    c = np.array([5], np.int64)
    assert _claim3(c) == (5, 6, 7) and c[0] == 8


def _warp_args(monkeypatch):
    """The warp kernel and its arguments for one small frame, as renderer.warp calls it."""
    import renderer.warp as W
    from renderer import RenderParams, render
    from renderer.phantoms import shepp_logan
    from renderer.volume import Volume

    cap = []
    run = W.threads.run

    def capture(backend, kernel, twin, args):
        if kernel.__name__.startswith("warp_"):
            cap.append((kernel, args))  # the warp's own call is not made
        else:
            run(backend, kernel, twin, args)

    monkeypatch.setattr(W.threads, "run", capture)
    vol = Volume(np.rint(shepp_logan(32) * 255).astype(np.uint8))
    render(vol, RenderParams(30, 20, 10, tf="grey"))
    monkeypatch.undo()
    return cap[-1]


def _fresh(args, rowq):
    """The arguments with new outputs (..., out, zfirst, counts, clip_out, rowq)."""
    a = list(args)
    a[-5] = np.full_like(a[-5], -1.0)  # out: -1 where no part wrote
    a[-4] = np.empty_like(a[-4])
    a[-3] = np.zeros_like(a[-3])
    a[-1] = rowq
    return a


def test_a_part_claiming_alone_renders_every_row_and_dealt_rows_only_its_own(monkeypatch):
    kernel, args = _warp_args(monkeypatch)
    whole = _fresh(args, np.zeros(0, np.int64))
    kernel(*whole, 0, 1)
    claimed = _fresh(args, np.zeros(1, np.int64))
    kernel(*claimed, 0, 2)  # the other part never asks: this one claims every row
    for g, w in zip(claimed[-5:-2], whole[-5:-2]):
        assert np.array_equal(g, w)
    dealt = _fresh(args, np.zeros(0, np.int64))
    kernel(*dealt, 0, 2)  # round-robin: the even rows, the odd ones untouched
    assert np.array_equal(dealt[-5][0::2], whole[-5][0::2])
    assert (dealt[-5][1::2] == -1.0).all()
