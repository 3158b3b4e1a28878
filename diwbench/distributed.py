"""One run over several hosts: JAX's own distributed runtime, one process per host.

Each process calls `initialize` before any JAX computation. The coordinator address, the
number of processes and this process's id come from the arguments, else from the environment
(DIWBENCH_COORDINATOR=HOST:PORT, DIWBENCH_NUM_PROCESSES, DIWBENCH_PROCESS_ID), else from the
cluster (SLURM, Open MPI and the other environments `jax.distributed.initialize()` detects by
itself). With none of them it does nothing: a single-process run.

    # host 0                                             # host 1
    diwbench train --task T --coordinator h0:1234 \\       diwbench train --task T --coordinator h0:1234 \\
        --num-processes 2 --process-id 0 --out runs/x       --num-processes 2 --process-id 1 --out runs/x

Brax's PPO then spreads the envs over every device of every process and averages the
gradients across all of them; process 0 writes the run's files.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

ENV = {"coordinator": "DIWBENCH_COORDINATOR", "num_processes": "DIWBENCH_NUM_PROCESSES",
       "process_id": "DIWBENCH_PROCESS_ID"}
_CLUSTER_MARKERS = ("SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """--coordinator, --num-processes, --process-id (a run over several hosts)."""
    g = parser.add_argument_group("several hosts (one process per host; see diwbench.distributed)")
    g.add_argument("--coordinator", metavar="HOST:PORT", help=f"process 0's address (or ${ENV['coordinator']})")
    g.add_argument("--num-processes", type=int, metavar="N", help=f"processes in the run (or ${ENV['num_processes']})")
    g.add_argument("--process-id", type=int, metavar="I", help=f"this process, 0 .. N-1 (or ${ENV['process_id']})")


def settings(coordinator: str | None = None, num_processes: int | None = None,
             process_id: int | None = None) -> dict[str, Any] | None:
    """The run's (coordinator, num_processes, process_id) from the arguments or the environment;
    {} for a cluster JAX detects by itself; None for one process. ValueError naming what is
    missing or wrong."""
    given = {"coordinator": coordinator, "num_processes": num_processes, "process_id": process_id}
    for key, var in ENV.items():
        if given[key] is None and os.environ.get(var):
            value = os.environ[var]
            try:
                given[key] = value if key == "coordinator" else int(value)
            except ValueError:
                raise ValueError(f"${var} must be an integer, got {value!r}") from None
    if all(v is None for v in given.values()):
        return {} if any(m in os.environ for m in _CLUSTER_MARKERS) else None
    missing = [k for k, v in given.items() if v is None]
    if missing:
        raise ValueError(f"a run over several hosts needs the coordinator, the number of processes and the process "
                         f"id; missing {', '.join('--' + m.replace('_', '-') for m in missing)}")
    n, i = given["num_processes"], given["process_id"]
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--process-id must be in [0, {n}) and --num-processes >= 1, got {i} of {n}")
    if ":" not in given["coordinator"]:
        raise ValueError(f"--coordinator must be HOST:PORT, got {given['coordinator']!r}")
    return given


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> dict[str, Any]:
    """Join the run (`jax.distributed.initialize`) when `settings` says it is one; returns the
    process's place in it: process_count, process_index, device_count, local_device_count."""
    import jax

    found = settings(coordinator, num_processes, process_id)
    if found is not None:
        jax.distributed.initialize(**({} if not found else {
            "coordinator_address": found["coordinator"], "num_processes": found["num_processes"],
            "process_id": found["process_id"]}))
    return {"process_count": jax.process_count(), "process_index": jax.process_index(),
            "device_count": jax.device_count(), "local_device_count": jax.local_device_count()}
