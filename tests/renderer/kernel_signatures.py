"""How many compiled signatures every numba dispatcher of the kernel package holds: a test
renders, and compares the counts before and after, to show that nothing was compiled (or
loaded from the cache) for a new argument type.  Shared by tests/renderer/test_shared_types.py
and tests/server/test_warmup.py."""

from __future__ import annotations

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import renderer._kernels as pkg


def signature_counts() -> dict[str, int]:
    """``"module.name"`` -> number of signatures, for every dispatcher of every module of
    renderer._kernels, and the warp kernel's per-path compilations (``variants.PATHS``)."""
    out = {}
    for m in pkgutil.iter_modules(pkg.__path__):
        mod = importlib.import_module(f"{pkg.__name__}.{m.name}")
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher):
                out[f"{m.name}.{name}"] = len(obj.signatures)
        for key, obj in getattr(mod, "PATHS", {}).items():
            out[f"{m.name}.PATHS[{key}]"] = len(obj.signatures)
    assert out
    return out
