"""Recordings of known flow physics, to check `diwbench mismatch` against (docs/log_format.md).

    python -m diwbench.recording.known_flow --out out/known_flow
    diwbench mismatch out/known_flow/lag.mcap --png out/known_flow/lag.png

Each is a simulated print by the path planner whose flow follows a model the replay leaves out:
"gain" (Outline-Tiny-v0 slice 0, 1.3x the nominal flow), "lag" (Infill-Tiny-v0 slice 0, two
runs, 1 - exp(-t / 0.8 s) after each run's start), "drift" (Outline-Tiny-v0 slice 0, 1.0 for
12 steps, then 0.7). The logs' flow_factor holds the truth.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

CASES = {
    "gain": ("Outline-Tiny-v0", lambda elapsed, t: np.full(len(t), 1.3)),
    "lag": ("Infill-Tiny-v0", lambda elapsed, t: 1.0 - np.exp(-elapsed / 0.8)),
    "drift": ("Outline-Tiny-v0", lambda elapsed, t: np.where(t < 12, 1.0, 0.7)),
}


def write_known_flow_log(name: str, path: str, steps: int = 40) -> int:
    """Write case `name` of CASES to `path`; returns its steps."""
    import diwbench
    from diwbench.control import calibration, planner
    from diwbench.recording.mismatch import run_clock
    from diwbench.recording.simulated import record_with_flow

    if name not in CASES:
        raise ValueError(f"known-flow case must be one of {list(CASES)}, got {name!r}")
    task, flow = CASES[name]
    env = diwbench.make(task)
    a = np.asarray(planner.action_for(calibration.speed_for(env), 0.0))
    actions = np.repeat(a[None], steps, axis=0)
    elapsed, _ = run_clock(env, 0, actions)
    return record_with_flow(path, env, 0, actions, flow(elapsed, np.arange(steps)), task=task, policy="baseline",
                           overwrite=True)  # this tool's own outputs: written anew on each run


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    parser = argparse.ArgumentParser(prog="python -m diwbench.recording.known_flow", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/known_flow", help="folder for NAME.mcap (default out/known_flow)")
    parser.add_argument("--only", choices=list(CASES), action="append", help="write only this case (repeatable)")
    args = parser.parse_args(argv)
    console = Console(stderr=True)
    for name in args.only or list(CASES):
        path = os.path.join(args.out, f"{name}.mcap")
        with console.status(f"simulating {name} ({CASES[name][0]})"):
            n = write_known_flow_log(name, path)
        console.print(f"{path}: {CASES[name][0]}, {n} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
