"""Which machine a benchmark ran on (printed with every table)."""

from __future__ import annotations

import os
import platform


def describe() -> str:
    model = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numba
    import numpy

    return (
        f"{model}, {os.cpu_count()} cores, numba {numba.__version__} with {numba.get_num_threads()} threads, "
        f"numpy {numpy.__version__}, Python {platform.python_version()}, {platform.system()} {platform.release()}"
    )


def _spin(n: int) -> float:
    import time

    t = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - t


def _spin_into(q, n: int) -> None:
    q.put(_spin(n))


def effective_cores(workers: int = 2, n: int = 2_000_000) -> float:
    """How many cores this VM actually gave at this moment: ``workers`` processes spin the
    same loop at once; ``workers * t(one alone) / mean t(each of them)`` (at most
    ``workers``).  The machine is shared: a value near 1 on 2 cores means the other core
    was busy elsewhere, and every parallel speedup measured then is capped near 1."""
    import multiprocessing as mp

    t1 = min(_spin(n) for _ in range(2))
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    procs = [ctx.Process(target=_spin_into, args=(q, n)) for _ in range(workers)]
    for p in procs:
        p.start()
    ts = [q.get() for _ in procs]
    for p in procs:
        p.join()
    return min(float(workers), workers * t1 / (sum(ts) / len(ts)))


def describe_load() -> str:
    """One line: the effective parallelism right now (2 processes) and the load average."""
    import os

    try:
        la = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        la = "?"
    return f"effective cores now (2 spinning processes): {effective_cores():.2f} of {os.cpu_count()}; load average {la}"


def code_version() -> str:
    """The commit the renderer was measured at, and whether renderer/ had local changes
    (the work tree is shared: numbers belong to the code that was there when they ran)."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "renderer"], cwd=root, capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "code: unknown (no git)"
    return f"code: commit {rev or '?'}" + (", renderer/ with uncommitted changes" if dirty else ", renderer/ clean")
