"""Private numba kernels.  Each kernel module ``X.py`` has a plain-numpy twin ``X_ref.py``
with the same signature and semantics; ``tests/renderer/test_kernels.py`` holds them equal."""
