"""Helpers shared by the benchmarks: device description and timing (JSON output: diwbench.jsonio)."""

from __future__ import annotations

import datetime
import os
import platform
import time
from typing import Any, Callable


def device_info() -> dict[str, Any]:
    """The JAX device the benchmark ran on, and the host, for the record."""
    import jax

    dev = jax.devices()[0]
    return {
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', dev.platform)}",
        "device_count": jax.device_count(),
        "jax": jax.__version__,
        "host_cpus": os.cpu_count(),
        "python": platform.python_version(),
        "date": datetime.date.today().isoformat(),
    }


def time_call(fn: Callable[[], Any], repeats: int, min_seconds: float = 0.0) -> float:
    """Median wall time (s) of `fn()`, which must block until its device work is done."""
    times = []
    start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start) < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= 10 * max(repeats, 1):
            break
    times.sort()
    return times[len(times) // 2]
