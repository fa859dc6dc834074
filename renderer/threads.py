"""Threads of this process for kernels that split their work into parts and release the GIL.

The kernels are compiled as plain (``nogil``) numba functions instead of ``parallel=True``
ones (``renderer._kernels.threaded``): numba's parallel compilation (the parfor passes and the
lowering of the loop body as a separate gufunc) took more than half of the warp kernel's cold
compile.  Their parallelism is here instead: the n parts of the warp claim its rows one at a time
from a counter they share (``renderer._kernels.rows``: the rows cost unevenly, and a core of
this shared machine may be taken away mid-frame), part ``p`` of the others does the p-th
contiguous share of the slices or table entries (the same work per slice); parts 1..n-1 run
on a pool of threads and part 0 on the calling thread.

The pool belongs to the process that made it: a process forked after a render (a render
worker, a test's process pool) starts its own on first use.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numba

_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_pool_pid = 0


def _executor(helpers: int) -> ThreadPoolExecutor:
    """This process's pool, with at least ``helpers`` threads."""
    global _pool, _pool_size, _pool_pid
    with _lock:
        if _pool is None or _pool_pid != os.getpid() or _pool_size < helpers:
            if _pool is not None and _pool_pid == os.getpid():
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=helpers, thread_name_prefix="permweb-part")
            _pool_size, _pool_pid = helpers, os.getpid()
        return _pool


def kernel_threads() -> int:
    """How many parts a kernel call is split into: numba's thread count (the render server
    sets it per worker with ``numba.set_num_threads``)."""
    return int(numba.get_num_threads())


def run(backend: str, kernel, twin, args: tuple) -> None:
    """``kernel(*args, part, nparts)`` in :func:`kernel_threads` parts for the numba backend;
    its numpy twin ``twin(*args)`` once, whole, otherwise."""
    if backend == "numba":
        run_parts(kernel, args, kernel_threads())
    else:
        twin(*args)


def run_parts(kernel, args: tuple, nparts: int) -> None:
    """Call ``kernel(*args, part, nparts)`` for every part in ``range(nparts)``, concurrently,
    and return when all are done (an exception of a part is raised after that)."""
    if nparts <= 1:
        kernel(*args, 0, 1)
        return
    pool = _executor(nparts - 1)
    futures = [pool.submit(kernel, *args, p, nparts) for p in range(1, nparts)]
    try:
        kernel(*args, 0, nparts)
    finally:
        for f in futures:
            f.result()
