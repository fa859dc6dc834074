"""Which row of its window a part of a threaded warp kernel renders next.

The warp kernel's rows cost unevenly (the middle rows cross the most volume), and on a
shared machine one of the cores may be taken away for part of a frame.  Rows dealt out
round-robin (part p renders p, p + n, p + 2n, ...) then leave one thread idle at the end
while the other still works.  So the parts claim their rows instead, one at a time, from a
counter they share: :func:`claim` is an atomic fetch-and-add on ``counter[0]``, and every
row is rendered exactly once, by whichever part asks first.  Rows are independent (each has
its own accumulators and counts), so the image does not depend on which part rendered a row.

Without the JIT (``NUMBA_DISABLE_JIT=1``) :func:`claim` is a plain-Python function under a
lock.
"""

from __future__ import annotations

import threading

from llvmlite import ir
from numba import config, types
from numba.extending import intrinsic


@intrinsic
def _claim(typingctx, counter):
    if not (isinstance(counter, types.Array) and counter.ndim == 1 and counter.dtype == types.int64
            and counter.mutable):
        return None
    sig = types.int64(counter)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        # monotonic: the counter publishes nothing; the caller joins the parts before it
        # reads what they wrote
        return builder.atomic_rmw("add", ary.data, ir.Constant(ir.IntType(64), 1), "monotonic")

    return sig, codegen


_lock = threading.Lock()


def _py_claim(counter):
    with _lock:
        k = int(counter[0])
        counter[0] = k + 1
    return k


#: claim(counter) -> int: ``counter[0]`` before this call added 1 to it (int64 [>= 1], writable).
claim = _py_claim if config.DISABLE_JIT else _claim
