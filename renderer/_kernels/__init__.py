"""Private numba kernels.  Each kernel module ``X.py`` has a plain-numpy twin ``X_ref.py``
with the same signature (less the trailing ``part, nparts`` of a ``threaded`` kernel: a twin
always does the whole) and semantics; ``tests/renderer/test_kernels.py`` holds them equal.
``copyprop``, ``inlinecopy`` and ``flagvalues`` are not kernels: they make numba compile
them faster (installed here).  ``variants`` compiles the warp kernel again per path and picks
one (the raycast twin serves them all)."""

import os as _os

import numba as _numba

# The render server forks workers and tests fork process pools after kernels have run.
# GNU OpenMP (numba's default "omp" layer here) aborts in a forked child; "workqueue" is
# fork-safe.  It is not safe for concurrent calls from several threads of one process,
# which PermWeb never makes (parallelism across requests is by processes).
if "NUMBA_THREADING_LAYER" not in _os.environ:
    _numba.config.THREADING_LAYER = "workqueue"

from . import copyprop as _copyprop  # noqa: E402  (numba is configured first)
from . import flagvalues as _flagvalues  # noqa: E402
from . import inlinecopy as _inlinecopy  # noqa: E402

_copyprop.install()
_inlinecopy.install()
_flagvalues.install()


def threaded(fn=None, *, contract: bool = False):
    """Decorator of a kernel entry point that ``renderer.threads`` runs in parts, one per
    thread: its last two parameters are ``part, nparts`` (which share of the work this call
    does), and it runs without the GIL.  ``@threaded`` or ``@threaded(contract=True)``.

    A plain function, not ``parallel=True``: numba's parallel compilation was more than half
    of a cold start.  No reference counting (``_nrt=False``; the kernels allocate nothing):
    every array handed to an inlined function (``sample`` takes seven) would otherwise cost an
    NRT incref and decref call per sample, which made the warp several times slower
    (docs/performance.md, fifth round).  The "numpy" error model (no ZeroDivisionError
    checks) is what parallel=True compiled loop bodies with.

    ``contract``: LLVM may fuse a multiply and the add or subtract of its product in the
    kernel's own code into one fused multiply-add (numba's ``fastmath={"contract"}``, C's
    ``-ffp-contract=fast``), which rounds once where the two operations round twice: the
    result is as exact or more, and within an ulp of the unfused one.  Only that: no
    reassociation, no NaN or infinity assumptions.  It covers the kernel's own operations,
    those of the functions inlined into it as numba IR and those the ``lanes`` intrinsics
    emit into it; never a ``helper``'s, which states its own flags.  The warp kernels use
    it: the sample positions and the compositing are shorter chains (docs/performance.md,
    nineteenth round).
    """
    if fn is None:
        return lambda f: threaded(f, contract=contract)
    opts = {"fastmath": {"contract"}} if contract else {}
    return _numba.njit(nogil=True, cache=True, _nrt=False, error_model="numpy", **opts)(fn)


def helper(fn):
    """Decorator of the kernels' small functions (a cell lookup, a blend, an un-shear).

    Each is compiled once per argument types as its own numba function, and LLVM inlines it
    into its callers.  ``@njit(inline="always")`` would copy its numba IR into every call
    site instead, and every numba pass of the caller would run over the copies (the warp
    kernel had dozens: eight corners per sample, for each sampling path).  As for the warp
    kernel: no reference counting (``_nrt=False``; they allocate nothing) and no
    ZeroDivisionError checks (``error_model="numpy"``).  Never contracted
    (``fastmath=False``, stated: numba gives a helper that sets no fastmath the flags of
    the kernel whose compilation first needs it, so an un-shear's rounding, and so the
    permutation, would depend on which kernel compiled first).
    """
    return _numba.njit(_nrt=False, error_model="numpy", fastmath=False)(fn)


@helper
def span(n, part, nparts):
    """[start, stop) of part ``part`` of ``nparts`` contiguous, nearly equal shares of range(n)."""
    return n * part // nparts, n * (part + 1) // nparts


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


def sources_digest(folder) -> str:
    """sha256 over the names and bytes of the ``*.py`` files in ``folder`` (a pathlib.Path)."""
    import hashlib

    return hashlib.sha256(b"".join(p.name.encode() + p.read_bytes() for p in sorted(folder.glob("*.py")))).hexdigest()


_digest: str | None = None


def _package_digest() -> str:
    """:func:`sources_digest` of this package, computed once per process (every kernel
    module asks at import)."""
    global _digest
    if _digest is None:
        from pathlib import Path

        _digest = sources_digest(Path(__file__).resolve().parent)
    return _digest


def follow_sources(*kernels) -> None:
    """Drop the on-disk numba cache of ``kernels`` when any source of this package changed.

    numba keys a cached kernel to the timestamp of the file that defines it, but the kernels
    inline device functions of sibling modules (``sampling``, ``shading``): an edit there
    would leave the cached machine code of the old version in use.  So every cached kernel
    remembers a digest of all the package's sources next to its cache index and flushes the
    index when the digest differs.  Without the JIT (``NUMBA_DISABLE_JIT=1``) there is no cache.
    """
    from pathlib import Path

    digest = _package_digest()
    for k in kernels:
        cache = getattr(k, "_cache", None)
        path = getattr(cache, "_cache_path", None)
        if path is None:
            continue
        stamp = Path(path) / f"{k.__name__}.sources"
        try:
            if stamp.read_text() == digest:
                continue
        except OSError:
            pass
        cache.flush()
        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.write_text(digest)
        except OSError:
            pass  # a read-only install: numba's cache is not written there either
