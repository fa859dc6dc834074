"""numba's copy-propagation data flow without its quadratic copying (a compile-time fix).

numba's parfor passes run copy propagation (``numba.core.ir_utils.copy_propagate``) over the
whole inlined warp kernel several times, and profiled, it was most of a cold compile: every
fixed-point iteration ``copy.deepcopy``-s the per-block sets of copies, and
``init_copy_propagate_data`` rebuilds the set of names a block assigns for every (block,
copy) pair.  The copies are (lhs, rhs) pairs of variable names - tuples of strings, which
are immutable - so a copy of each set computes the same thing, and the assigned names
need building once per block.  :func:`copy_propagate` and :func:`init_copy_propagate_data`
below are numba's two functions with exactly those two changes; same inputs, same results
(``tests/renderer/test_copyprop.py`` runs both on real IR).

:func:`install` puts them in place of numba's, but only if numba's source of both is the
one they were derived from (``NUMBA_SOURCES``, by digest): with any other numba version
nothing is replaced and numba's own run.  Nothing here changes what is compiled, only how
fast.

The two functions are derived from numba's ``numba/core/ir_utils.py`` (numba 0.68.1),
Copyright (c) 2012, Anaconda, Inc. and others, under the BSD 2-Clause license.
"""

from __future__ import annotations

import hashlib
import inspect

#: sha256 of the source of numba's (copy_propagate, init_copy_propagate_data), numba 0.68.1.
NUMBA_SOURCES = ("b607f90ff29db1cef4a6ca4f00481dd308f300e829154053daea3d3066305b62",
                 "5cf4a6ab79e0dee0034580443f4e12d5e962e26f31388616bb73193c845918b1")


def source_digest(fn) -> str:
    """sha256 (hex) of the source text of function ``fn``."""
    return hashlib.sha256(inspect.getsource(fn).encode()).hexdigest()


def known_sources(fns, digests) -> bool:
    """Whether the source of each function in ``fns`` has the digest at the same place in
    ``digests`` (False where there is no source to read, e.g. a frozen install)."""
    try:
        return tuple(source_digest(f) for f in fns) == tuple(digests)
    except (OSError, TypeError):
        return False


def init_copy_propagate_data(blocks, entry, typemap):
    """numba's ``init_copy_propagate_data``, with each block's assigned names built once."""
    from numba.core.ir_utils import get_block_copies

    gen_copies, extra_kill = get_block_copies(blocks, typemap)
    all_copies = set()
    for s in gen_copies.values():
        all_copies |= s
    kill_copies = {}
    for label, gen_set in gen_copies.items():
        kill = kill_copies[label] = set()
        extra = extra_kill[label]
        assigned = {lhs for lhs, rhs in gen_set}
        for lhs, rhs in all_copies:
            if lhs in extra or rhs in extra:
                kill.add((lhs, rhs))
            if (lhs, rhs) not in gen_set and (lhs in assigned or rhs in assigned):
                kill.add((lhs, rhs))
    in_copies = {label: all_copies.copy() for label in blocks.keys()}
    in_copies[entry] = set()
    out_copies = {}
    for label in blocks.keys():
        out_copies[label] = gen_copies[label] | (in_copies[label] - kill_copies[label])
    out_copies[entry] = gen_copies[entry]
    return gen_copies, all_copies, kill_copies, in_copies, out_copies


def _snapshot(out_copies: dict) -> dict:
    """What ``copy.deepcopy(out_copies)`` gives for sets of tuples of strings."""
    return {label: set(s) for label, s in out_copies.items()}


def copy_propagate(blocks, typemap):
    """numba's ``copy_propagate`` (in_b = intersection of the predecessors' out, out_b =
    gen_b | (in_b - kill_b), to a fixed point), with shallow snapshots of the out sets."""
    from numba.core import config
    from numba.core.analysis import compute_cfg_from_blocks

    cfg = compute_cfg_from_blocks(blocks)
    entry = cfg.entry_point()
    gen_copies, all_copies, kill_copies, in_copies, out_copies = init_copy_propagate_data(blocks, entry, typemap)
    old_point = None
    new_point = _snapshot(out_copies)
    while old_point != new_point:
        for label in blocks.keys():
            if label == entry:
                continue
            predecs = [i for i, _d in cfg.predecessors(label)]
            in_copies[label] = out_copies[predecs[0]].copy()
            for p in predecs:
                in_copies[label] &= out_copies[p]
            out_copies[label] = gen_copies[label] | (in_copies[label] - kill_copies[label])
        old_point = new_point
        new_point = _snapshot(out_copies)
    if config.DEBUG_ARRAY_OPT >= 1:
        print("copy propagate out_copies:", out_copies)
    return in_copies, out_copies


_installed: bool | None = None
#: numba's own (copy_propagate, init_copy_propagate_data), as found by :func:`install`.
originals: tuple = ()


def install() -> bool:
    """Replace numba's two functions (in ``numba.core.ir_utils`` and where
    ``numba.parfors.parfor`` imported them) if numba's sources are the known ones; returns
    whether they are replaced.  Idempotent."""
    global _installed, originals
    if _installed is not None:
        return _installed
    from numba.core import ir_utils
    from numba.parfors import parfor

    originals = (ir_utils.copy_propagate, ir_utils.init_copy_propagate_data)
    replaced = known_sources(originals, NUMBA_SOURCES) and parfor.copy_propagate is ir_utils.copy_propagate
    if replaced:
        ir_utils.copy_propagate = parfor.copy_propagate = copy_propagate
        ir_utils.init_copy_propagate_data = init_copy_propagate_data
    _installed = replaced
    return replaced
