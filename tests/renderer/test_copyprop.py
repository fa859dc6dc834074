"""renderer._kernels.copyprop: numba's copy-propagation data flow, without the quadratic
copies, computes exactly what numba's own does - on the IR of the warp kernel and of small
functions with loops and branches - and is installed on the numba version it was derived from."""

from __future__ import annotations

import collections
import hashlib
import inspect

import numba
import pytest
from numba.core import ir_utils
from numba.core.compiler import run_frontend

from renderer._kernels import copyprop
from renderer._kernels.raycast import warp_composite
from renderer._kernels.sampling import sample


def _loops(a, n):
    s = 0.0
    t = a
    for i in range(n):
        u = t
        if i % 3:
            t = s
            s = u + i
        else:
            v = s
            s = v
        while s > 10:
            w = s
            s = w / 2
    return s, t


def _branches(x, y):
    a = x
    b = a
    if x > y:
        c = b
        a = y
    else:
        c = a
    d = c
    return a + b + d


# (with NUMBA_DISABLE_JIT the kernels are the plain Python functions: no py_func)
FUNCTIONS = [getattr(warp_composite, "py_func", warp_composite), getattr(sample, "py_func", sample), _loops, _branches]


class _OneType(collections.defaultdict):
    """A typemap in which every variable has the same type: every copy a = b is a copy."""

    def __missing__(self, key):
        return numba.float64


def _blocks(fn):
    return run_frontend(fn).blocks


def test_installed_exactly_when_numba_is_the_version_it_was_derived_from():
    orig_cp, orig_init = copyprop.originals
    known = tuple(hashlib.sha256(inspect.getsource(f).encode()).hexdigest() for f in (orig_cp, orig_init)) \
        == copyprop.NUMBA_SOURCES
    assert copyprop.install() is known
    if known:
        assert ir_utils.copy_propagate is copyprop.copy_propagate
        assert ir_utils.init_copy_propagate_data is copyprop.init_copy_propagate_data
        from numba.parfors import parfor
        assert parfor.copy_propagate is copyprop.copy_propagate


@pytest.mark.parametrize("fn", FUNCTIONS, ids=lambda f: f.__name__)
def test_initial_data_flow_equals_numbas(fn):
    blocks = _blocks(fn)
    entry = min(blocks)
    _, orig_init = copyprop.originals
    want = orig_init(blocks, entry, _OneType())
    got = copyprop.init_copy_propagate_data(blocks, entry, _OneType())
    assert got == want
    assert sum(len(s) for s in want[0].values()) > 0  # there are copies to propagate


@pytest.mark.parametrize("fn", FUNCTIONS, ids=lambda f: f.__name__)
def test_copy_propagation_equals_numbas(fn, monkeypatch):
    orig_cp, orig_init = copyprop.originals
    monkeypatch.setattr(ir_utils, "init_copy_propagate_data", orig_init)  # numba's, all the way down
    want = orig_cp(_blocks(fn), _OneType())
    monkeypatch.undo()
    got = copyprop.copy_propagate(_blocks(fn), _OneType())
    assert got == want
    assert any(want[0].values())  # some block receives copies from its predecessors
