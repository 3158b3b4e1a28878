"""A privileged reference for the speed channel: the speed set from the flow-noise factor of the
coming step, which the simulator knows and no observation shows.

    v = speed_mm_s * factor,   offset 0                                           (mm/s)

where factor is the flow multiplier that the env's noise model gives this step's 0.315 mm. The
bead's volume per mm is then the noise-free one at `speed_mm_s`: the noise is cancelled
exactly, ahead of time. A controller that sees only the view can at best infer the factor from
beads already laid, so this bounds what speed feedback on flow noise can gain on a task. It
is a diagnostic of the simulator, not a controller for a printer.

    python -m baselines.flow_oracle --task Outline-Noisy-v0 --speed 1.27 --json out.json --png out.png

prints every slice of the split with the calibrated path planner and with the oracle, under the
same flow-noise draws (the episode key of slice i is fold_in(PRNGKey(seed), i) in both
batches, as in `brax_ppo eval`), and reports the paired improvement (planner minus oracle).

It is our own because it reads the env's noise state inside a step, which no library does.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs.print_env import MAX_SPEED_MM_S, MIN_SPEED_MM_S, STEP_MM, speed_action


class FlowOracleEnv:
    """`env` whose step ignores the action given and commands speed_mm_s * (this step's flow
    factor), offset 0. Everything else is `env`'s (attribute access is passed through)."""

    def __init__(self, env, speed_mm_s: float):
        if not MIN_SPEED_MM_S <= float(speed_mm_s) <= MAX_SPEED_MM_S:
            raise ValueError(f"speed_mm_s must be in [{MIN_SPEED_MM_S}, {MAX_SPEED_MM_S}] mm/s, got {speed_mm_s}")
        self._env = env
        self.speed_mm_s = float(speed_mm_s)

    def __getattr__(self, name):
        return getattr(self._env, name)

    def oracle_action(self, state) -> jax.Array:
        """(2,) action of the oracle for one env's state."""
        _, factor = self._env.noise_params.step(state.pipeline_state.noise, STEP_MM)
        v = jnp.clip(self.speed_mm_s * factor, MIN_SPEED_MM_S, MAX_SPEED_MM_S)
        return jnp.stack([speed_action(v), jnp.zeros(())]).astype(jnp.float32)

    def reset_to(self, rng, slice_index):
        return self._env.reset_to(rng, slice_index)

    def step(self, state, action):
        del action
        return self._env.step(state, self.oracle_action(state))


def compare_with_planner(task: str, speed_mm_s: float, split: str = "held_out", max_slices: int | None = None,
                         seed: int = 0, png: str | None = None, console=None, progress: bool = True,
                         env_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The planner and the flow oracle on `split` of `task`, paired by slice (module doc)."""
    from rich.console import Console

    from baselines import calibration, path_planner
    from baselines.brax_ppo import SPLITS, make_env
    from baselines.evaluation_stats import paired_slices, plot_improvement, summary_title
    from diwbench.evaluate import print_slices, progress_bar

    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    if max_slices is not None and max_slices < 1:
        raise ValueError(f"max_slices must be >= 1, got {max_slices}")
    env = make_env(task, split=SPLITS[split], **(env_overrides or {}))
    if env.noise_amplitude == 0:
        raise ValueError(f"task {task!r} has no flow noise (noise = 0): the oracle is the constant speed")
    oracle = FlowOracleEnv(env, speed_mm_s)
    console = console or Console(stderr=True)
    n = int(env.n_slices) if max_slices is None else min(int(env.n_slices), max_slices)
    idx = np.arange(n)
    planner = path_planner.make_policy(env)
    out: dict[str, Any] = {}
    for name, e, fn in (("planner", env, planner), ("oracle", oracle, planner)):  # the oracle ignores fn
        console.print(f"[bold]flow oracle[/bold] {task} {SPLITS[split]}: {name}, {n} slices")
        with progress_bar(console, int(env.episode_limit), n, enabled=progress) as on_chunk:
            res = print_slices(e, fn, idx, jax.random.PRNGKey(seed), on_chunk=on_chunk)
        out[name] = {k: np.asarray(res[k]) for k in ("average_offset_mm", "under_mm", "over_mm", "steps", "done")}
    stats, improvement, table = paired_slices(out["planner"], out["oracle"], names=("planner", "oracle"))
    result: dict[str, Any] = {
        "task": task, "split": SPLITS[split], "seed": seed, "n_slices": n, "env_overrides": dict(env_overrides or {}),
        "oracle_speed_mm_s": speed_mm_s, "planner_speed_mm_s": calibration.speed_for(env),
        "device": jax.devices()[0].platform, "average_offset": stats,
        "slices": table,
    }
    if png:
        plot_improvement(improvement, png, labels=[str(i) for i in idx],
                         title=summary_title(f"{task} {SPLITS[split]}: planner - flow oracle {speed_mm_s:g} mm/s", stats))
        result["png"] = png
    return result


def build_parser() -> argparse.ArgumentParser:
    from baselines.brax_ppo import _env_override
    from baselines.evaluation_stats import add_paired_arguments

    p = argparse.ArgumentParser(prog="python -m baselines.flow_oracle", description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True, help="a task id with flow noise, e.g. Outline-Noisy-v0")
    p.add_argument("--speed", type=float, required=True, metavar="MM_S", help="speed at flow factor 1 (mm/s)")
    add_paired_arguments(p)
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="an override for diwbench.make (JSON value), repeatable")
    return p


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    from baselines.evaluation_stats import emit_json, summary_line

    args = build_parser().parse_args(argv)
    console = Console(stderr=True)
    try:
        out = compare_with_planner(args.task, args.speed, args.split, args.slices, args.seed, args.png,
                                   console=console, progress=not args.no_progress, env_overrides=dict(args.env))
    except (ValueError, KeyError) as err:
        console.print(f"[red]baselines.flow_oracle: {err}[/red]")
        return 2
    console.print(f"flow oracle {args.speed:g} mm/s vs planner: " + summary_line(out["average_offset"]))
    emit_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
