"""Shared by the benchmarks: timing and a description of the machine they ran on."""

import os
import platform
import statistics
import time

import numba
import numpy as np
import scipy


def median_time(call, repeats):
    """Median wall time (s) of ``repeats`` calls, and the last call's result."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = call()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def machine():
    """Cores, threads and library versions, for the record of a benchmark."""
    return {"cores": os.cpu_count(), "numba_threads": numba.get_num_threads(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__}
