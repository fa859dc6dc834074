"""renderer._kernels.flagvalues: numba's TargetConfig.values built from the class defaults
gives the same dict as numba's own, for default flags and flags with options set,
and is installed on the numba version it was derived from."""

from __future__ import annotations

import hashlib
import inspect

from numba.core import compiler, targetconfig

from renderer._kernels import flagvalues


def _configs():
    plain = compiler.Flags()
    some = compiler.Flags()
    some.nrt = True
    some.error_model = "numpy"
    some.boundscheck = True
    some.fastmath = {"contract"}
    default_set = compiler.Flags()
    default_set.nrt = compiler.Flags.options["nrt"].default  # set explicitly to its default
    return [plain, some, default_set, compiler.DEFAULT_FLAGS, some.copy()]


def test_values_equal_numbas_in_keys_order_and_values():
    for cfg in _configs():
        mine, numbas = flagvalues.values(cfg), flagvalues.original(cfg)
        assert list(mine.items()) == list(numbas.items())
        assert mine is not flagvalues.values(cfg)  # a new dict each time: callers may keep it


def test_hash_and_equality_follow_the_values():
    a, b = compiler.Flags(), compiler.Flags()
    b.nrt = compiler.Flags.options["nrt"].default
    assert a == b and hash(a) == hash(b)
    b.nrt = not b.nrt
    assert a != b


def test_installed_exactly_when_numba_is_the_version_it_was_derived_from():
    srcs = (flagvalues.original, targetconfig._MetaTargetConfig.__init__)
    known = tuple(hashlib.sha256(inspect.getsource(f).encode()).hexdigest() for f in srcs) == flagvalues.NUMBA_SOURCES
    assert flagvalues.install() is known
    assert (targetconfig.TargetConfig.values is flagvalues.values) is known
