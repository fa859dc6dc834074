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
