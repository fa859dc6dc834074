"""Private numba kernels.  Each kernel module ``X.py`` has a plain-numpy twin ``X_ref.py``
with the same signature and semantics; ``tests/renderer/test_kernels.py`` holds them equal."""

import os as _os

import numba as _numba

# The render server forks workers and tests fork process pools after kernels have run.
# GNU OpenMP (numba's default "omp" layer here) aborts in a forked child; "workqueue" is
# fork-safe.  It is not safe for concurrent calls from several threads of one process,
# which PermWeb never makes (parallelism across requests is by processes).
if "NUMBA_THREADING_LAYER" not in _os.environ:
    _numba.config.THREADING_LAYER = "workqueue"


def readonly(a):
    """A read-only view of ``a`` (no copy).  numba compiles one machine-code version per
    argument type, and a writable and a read-only array of the same dtype and layout are two
    types: every volume a kernel reads goes in read-only, so in-process arrays and the render
    workers' shared-memory ones (always read-only) share one compiled version."""
    if not a.flags.writeable:
        return a
    v = a.view()
    v.flags.writeable = False
    return v
