"""renderer._kernels.inlinecopy: numba's IR inlining with one scope copy per copied IR
produces exactly the IR that numba's own does - for call sites that numba inlines - and is installed on the numba version it was
derived from."""

from __future__ import annotations

import io

import pytest
from numba.core import ir, ir_utils
from numba.core.compiler import run_frontend
from numba.core.inline_closurecall import InlineWorker

from renderer._kernels import copyprop, inlinecopy, raycast, sampling, shading


def _py(f):
    return getattr(f, "py_func", f)  # with NUMBA_DISABLE_JIT the kernels are plain functions


def _call_sites(func_ir, callee_name):
    """(label, index) of every statement of ``func_ir`` that calls the global ``callee_name``."""
    sites = []
    for label, block in func_ir.blocks.items():
        for i, stmt in enumerate(block.body):
            if isinstance(stmt, ir.Assign) and isinstance(stmt.value, ir.Expr) and stmt.value.op == "call":
                d = func_ir.get_definition(stmt.value.func)
                if isinstance(d, (ir.Global, ir.FreeVar)) and d.name == callee_name:
                    sites.append((label, i))
    return sites


def _inlined(impl, caller, callee_ir, site, label_start):
    """The dump of ``caller``'s IR after inlining ``callee_ir`` at ``site`` with ``impl``, the
    label counter started at ``label_start``; and the inliner's returned parts."""
    func_ir = run_frontend(caller)
    label, i = _call_sites(func_ir, site)[0]
    ir_utils._the_max_label._value = label_start
    original, blocks, var_dict, new_blocks = impl(InlineWorker(), func_ir, func_ir.blocks[label], i, callee_ir, ())
    out = io.StringIO()
    func_ir.dump(file=out)
    orig = io.StringIO()
    original.dump(file=orig)
    return out.getvalue(), orig.getvalue(), sorted(blocks), {k: v.name for k, v in var_dict.items()}, \
        [lbl for lbl, _ in new_blocks]


# call sites that numba inlines (inline="always"): the sampler and the shading in the warp
# kernel, the shaded colour in the corner helper
CASES = [(raycast.warp_composite, sampling.sample, "sample"), (raycast.warp_composite, shading.shade_factor, "shade_factor"),
         (sampling._corner_rgb, sampling._shaded_rgb, "_shaded_rgb")]


def test_installed_exactly_when_numba_is_the_version_it_was_derived_from():
    known = copyprop.source_digest(inlinecopy.original) == inlinecopy.NUMBA_SOURCE
    assert inlinecopy.install() is known
    assert (InlineWorker.inline_ir is inlinecopy.inline_ir) is known


@pytest.mark.parametrize("caller, callee, name", CASES, ids=lambda c: getattr(c, "__name__", c))
def test_inlining_gives_numbas_ir(caller, callee, name):
    callee_ir = run_frontend(_py(callee))
    assert len(callee_ir.blocks) > 1  # several blocks share the scope that used to be copied per block
    start = ir_utils._the_max_label._value
    try:
        want = _inlined(inlinecopy.original, _py(caller), callee_ir, name, start)
        got = _inlined(inlinecopy.inline_ir, _py(caller), callee_ir, name, start)
    finally:
        ir_utils._the_max_label._value = max(ir_utils._the_max_label._value, start)
    assert got == want
    assert want[3]  # the callee's variables were renamed into the caller


def test_copied_blocks_share_one_scope_equal_to_the_original():
    callee_ir = run_frontend(_py(sampling.sample))
    copied = inlinecopy._copy_ir(callee_ir)
    scopes = {id(b.scope) for b in copied.blocks.values()}
    assert len(scopes) == 1
    scope = next(iter(copied.blocks.values())).scope
    original = next(iter(callee_ir.blocks.values())).scope
    assert scope is not original
    assert sorted(scope.localvars._con) == sorted(original.localvars._con)
    assert sorted(copied.blocks) == sorted(callee_ir.blocks)
    for label, block in copied.blocks.items():
        assert block is not callee_ir.blocks[label]
        assert [str(s) for s in block.body] == [str(s) for s in callee_ir.blocks[label].body]
