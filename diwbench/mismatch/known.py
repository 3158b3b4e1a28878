"""Recordings of known physics, simulated, to check `diwbench mismatch` against (docs/mismatch.md).

    python -m diwbench.mismatch.known --out out/known
    diwbench mismatch out/known/lag.mcap --report out/known/lag

Each is a print by the path planner in the simulator with an effect of the library on
(`diwbench.envs.effects`), logged as a print of the nominal task (the log's overrides do not
name the effect; its `env` metadata and flow factors hold the truth). CASES: name -> (task,
effects).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

CASES = {
    "gain": ("Outline-Tiny-v0", {"flow_gain": 1.3}),
    "lag": ("Infill-Tiny-v0", {"pressure_lag_s": 0.8}),
    "drift": ("Outline-Tiny-v0", {"flow_drift_per_s": -0.025}),
    "tilt": ("Infill-Tiny-v0", {"bed_tilt_x": 0.03}),
    "camera": ("Outline-Tiny-v0", {"camera_gain": 0.8, "camera_bias": 0.03}),
}


def write_known_log(task: str, effects: dict[str, float], path: str, steps: int = 60, slice_index: int = 0,
                    seed: int = 0, overwrite: bool = False) -> int:
    """Simulate the planner's print of `task`'s slice under `effects` and log it as a print of
    the nominal task; returns the steps written. overwrite: replace a file at `path` (default:
    LogExistsError naming it)."""
    import diwbench
    from diwbench.control import calibration, planner
    from diwbench.recording.simulated import record_with_flow

    nominal = diwbench.make(task)
    env = diwbench.make(task, effects=effects)
    a = np.asarray(planner.action_for(calibration.speed_for(nominal), 0.0))
    actions = np.repeat(a[None], steps, axis=0)
    return record_with_flow(path, env, slice_index, actions, np.ones(steps), task=task, seed=seed, policy="baseline",
                           overwrite=overwrite)


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    parser = argparse.ArgumentParser(prog="python -m diwbench.mismatch.known", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/known", help="folder for NAME.mcap (default out/known)")
    parser.add_argument("--only", choices=list(CASES), action="append", help="write only this case (repeatable)")
    args = parser.parse_args(argv)
    console = Console(stderr=True)
    for name in args.only or list(CASES):
        task, effects = CASES[name]
        path = os.path.join(args.out, f"{name}.mcap")
        with console.status(f"simulating {name} ({task}, {effects})"):
            n = write_known_log(task, effects, path, overwrite=True)  # this tool's own outputs: written anew
        console.print(f"{path}: {task} under {effects}, {n} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
