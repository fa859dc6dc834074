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
