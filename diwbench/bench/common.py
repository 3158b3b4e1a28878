"""Helpers shared by the benchmarks: device description, timing, JSON output."""

from __future__ import annotations

import datetime
import json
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


def write_json(path: str, obj: Any) -> None:
    """Write `obj` to `path` atomically (a crash leaves the old file or the new one, whole)."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def emit_json(target: str | None, obj: Any) -> bool:
    """A command's `--json [FILE]`: write `obj` to FILE (atomically), or print it to stdout for
    "-" (the flag without a file); nothing for None. True if it went to stdout, where the
    command then prints nothing else."""
    if not target:
        return False
    if target == "-":
        print(json.dumps(obj, indent=2))
        return True
    write_json(target, obj)
    return False
