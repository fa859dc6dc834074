"""numba's IR inlining without its quadratic copy of the callee (a compile-time fix).

The kernels' larger device functions are inlined into numba's IR (``inline="always"``: the
sampler and the shading in the warp kernel), and for each call site numba's
``InlineWorker.inline_ir`` copies the callee's IR twice, block by block, each block with
``copy.deepcopy`` on its own.  A block refers to the function's scope (every variable of the
function), so each block's deepcopy copies the whole scope again: (blocks x variables) work
per call site.  When ``sample``'s own helpers were inlined into it too, profiled, these
copies were most of the "inline_inlinables" pass and a third of a cold compile (its small
helpers are ``renderer._kernels.helper`` functions now, which numba does not inline).

:func:`inline_ir` below is numba's method with one change: the scope of the callee is copied
once per copy of the IR, and every block's deepcopy is given that copy (through deepcopy's
memo) instead of making its own.  The blocks themselves are copied as before, one deepcopy
each.  numba already requires the copied blocks to have one scope (it asserts that their
scopes compare equal and uses the first); now they are one object.  Same IR out
(``tests/renderer/test_inlinecopy.py`` compares numba's and this one's on real kernels).

:func:`install` puts it in place of numba's only if numba's source of the method is the one
it was derived from (``NUMBA_SOURCE``, by digest); with any other numba nothing is replaced.

Upstream: numba issue #8989 ("Spurious deep copies in inlining", open) reports the same
copies in the same method; numba PR #9245 (merged in 2023, so in 0.68) made each variable's
copy cheaper (it no longer copies the source location) but kept one copy of the scope per
block.

Derived from numba's ``numba/core/inline_closurecall.py`` (numba 0.68.1), Copyright (c) 2012,
Anaconda, Inc. and others, under the BSD 2-Clause license.
"""

from __future__ import annotations

import copy

from .copyprop import known_sources

#: sha256 of the source of numba's ``InlineWorker.inline_ir``, numba 0.68.1.
NUMBA_SOURCE = "26fd2b7600c9d9295c925c2dd4d498929ef6ae43c09bf285298255527da5362b"


def _copy_ir(the_ir):
    """A copy of ``the_ir`` whose blocks share one copy of each scope (numba: one per block)."""
    kernel_copy = the_ir.copy()
    kernel_copy.blocks = {}
    scopes = {}
    for block_label, block in the_ir.blocks.items():
        key = id(block.scope)
        if key not in scopes:
            scopes[key] = copy.deepcopy(block.scope)
        kernel_copy.blocks[block_label] = copy.deepcopy(block, {key: scopes[key]})
    return kernel_copy


def inline_ir(self, caller_ir, block, i, callee_ir, callee_freevars, arg_typs=None):
    """numba's ``InlineWorker.inline_ir`` (inline ``callee_ir`` into ``caller_ir`` at statement
    ``i`` of ``block``), with the callee's IR copied by :func:`_copy_ir`."""
    from numba.core import inline_closurecall as icc
    from numba.core import ir, ir_utils

    callee_ir = _copy_ir(callee_ir)
    if self.validator is not None:
        self.validator(callee_ir)
    callee_ir_original = _copy_ir(callee_ir)
    scope = block.scope
    instr = block.body[i]
    call_expr = instr.value
    callee_blocks = callee_ir.blocks

    # 1. relabel callee_ir by adding an offset
    max_label = max(ir_utils._the_max_label.next(), max(caller_ir.blocks.keys()))
    callee_blocks = ir_utils.add_offset_to_labels(callee_blocks, max_label + 1)
    callee_blocks = ir_utils.simplify_CFG(callee_blocks)
    callee_ir.blocks = callee_blocks
    min_label = min(callee_blocks.keys())
    max_label = max(callee_blocks.keys())
    ir_utils._the_max_label.update(max_label)
    self.debug_print("After relabel")
    icc._debug_dump(callee_ir)

    # 2. rename all local variables in callee_ir with new locals created in caller_ir
    callee_scopes = icc._get_all_scopes(callee_blocks)
    self.debug_print("callee_scopes = ", callee_scopes)
    assert len(callee_scopes) == 1
    callee_scope = callee_scopes[0]
    var_dict = {}
    for var in tuple(callee_scope.localvars._con.values()):
        if not (var.name in callee_freevars):
            inlined_name = icc._created_inlined_var_name(callee_ir.func_id.unique_name, var.name)
            new_var = scope.redefine(inlined_name, loc=var.loc)
            callee_scope.redefine(inlined_name, loc=var.loc)
            var_dict[var.name] = new_var
    self.debug_print("var_dict = ", var_dict)
    ir_utils.replace_vars(callee_blocks, var_dict)
    self.debug_print("After local var rename")
    icc._debug_dump(callee_ir)

    # 3. replace formal parameters with actual arguments
    callee_func = callee_ir.func_id.func
    args = icc._get_callee_args(call_expr, callee_func, block.body[i].loc, caller_ir)

    # 4. Update typemap
    if self._permit_update_type_and_call_maps:
        if arg_typs is None:
            raise TypeError("arg_typs should have a value not None")
        self.update_type_and_call_maps(callee_ir, arg_typs)
        callee_blocks = callee_ir.blocks

    self.debug_print("After arguments rename: ")
    icc._debug_dump(callee_ir)

    icc._replace_args_with(callee_blocks, args)
    # 5. split caller blocks into two
    new_blocks = []
    new_block = ir.Block(scope, block.loc)
    new_block.body = block.body[i + 1:]
    new_label = ir_utils.next_label()
    caller_ir.blocks[new_label] = new_block
    new_blocks.append((new_label, new_block))
    block.body = block.body[:i]
    block.body.append(ir.Jump(min_label, instr.loc))

    # 6. replace Return with assignment to LHS
    topo_order = ir_utils.find_topo_order(callee_blocks)
    icc._replace_returns(callee_blocks, instr.target, new_label)

    if instr.target.name in caller_ir._definitions and call_expr in caller_ir._definitions[instr.target.name]:
        caller_ir._definitions[instr.target.name].remove(call_expr)

    # 7. insert all new blocks, and add back definitions
    for label in topo_order:
        block = callee_blocks[label]
        block.scope = scope
        icc._add_definitions(caller_ir, block)
        caller_ir.blocks[label] = block
        new_blocks.append((label, block))
    self.debug_print("After merge in")
    icc._debug_dump(caller_ir)

    return callee_ir_original, callee_blocks, var_dict, new_blocks


_installed: bool | None = None
#: numba's own ``InlineWorker.inline_ir``, as found by :func:`install`.
original = None


def install() -> bool:
    """Replace numba's ``InlineWorker.inline_ir`` if its source is the known one; returns
    whether it is replaced.  Idempotent."""
    global _installed, original
    if _installed is not None:
        return _installed
    from numba.core.inline_closurecall import InlineWorker

    original = InlineWorker.inline_ir
    known = known_sources((original,), (NUMBA_SOURCE,))
    if known:
        InlineWorker.inline_ir = inline_ir
    _installed = known
    return known
