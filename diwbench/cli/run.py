"""`diwbench run`: print one slice of a task with a policy and report the paper's metrics.

    diwbench run --task Outline-v0 --policy baseline --slice 3 --png out/run.png --json
    diwbench run --task Outline-Noisy-v0 --policy constant:1.2,0.05 --slice 0 --video out/run.mp4
    diwbench run --task Outline-Noisy-v0 --policy runs/ppo/ --slice 0     # a PPO checkpoint
    diwbench run --task Outline-Tiny-Noisy-v0 --slice 0 --log logs/print.mcap   # log it (MCAP), see diwbench replay
    diwbench run --task Outline-Tiny-Noisy-v0 --slice 0 --log                   # logs/<task>-slice0-s0-<UTC>.mcap

The log is written step by step while the print runs: a print that is killed leaves every step
done before (`diwbench log --recover` makes such a file whole for other MCAP tools); Ctrl-C or
SIGTERM closes it with a summary that says so. An existing log is never written over without
--force.

POLICY: a controller by name (`diwbench.control.spec`): `baseline` (the calibrated path planner),
`constant:SPEED_MM_S,OFFSET_MM`, `width-feedback[:GAIN]`, `width-integral[:GAIN]`,
`width-integral-path[:GAIN]`, `flow-estimate[:GAIN]`, a PPO run directory or a policy bundle. The
env is made with the overrides a checkpoint was trained with (`--env` of its run) and those the
controller needs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal

from diwbench.cli.arguments import positive_int
from diwbench.control.spec import POLICY_HELP, env_overrides_for, parse_policy
from diwbench.jsonio import write_json


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed in [0, 2**32), got {text!r}") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"expected an integer seed in [0, 2**32), got {value}")
    return value


class Terminated(Exception):
    """SIGTERM arrived during the print."""


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM raises Terminated in the main thread while the block runs, so that what it has
    open (the log) closes with a summary that says why the print stopped."""
    def handler(signum, frame):
        raise Terminated("terminated by SIGTERM")

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave SIGTERM as it is
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, help="task id (`diwbench tasks` lists them)")
    parser.add_argument("--policy", default="baseline", help=POLICY_HELP)
    parser.add_argument("--slice", type=int, default=0, help="index of the slice in the task's split (default 0)")
    parser.add_argument("--split", default=None, help="override the task's split (train, held_out, all)")
    parser.add_argument("--seed", type=_seed, default=0, help="seed of the flow-noise draw (default 0)")
    parser.add_argument("--max-steps", type=positive_int, default=None,
                        help="step limit, >= 1 (default: the task's episode_limit)")
    parser.add_argument("--png", metavar="OUT", help="write target / deposit / under (blue) and over (red) here")
    parser.add_argument("--video", metavar="OUT", help="write a video of the print (.mp4 or .gif)")
    parser.add_argument("--log", metavar="OUT.mcap", nargs="?", const="",
                        help="write the print as a print log while it runs (MCAP: every step's command, nozzle, flow, "
                             "view, and the heightfield; docs/log_format.md); no OUT: logs/<task>-slice<N>-s<seed>-<UTC>.mcap")
    parser.add_argument("--force", action="store_true", help="write the log over an existing file of that name")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the metrics as JSON to FILE (no FILE: to stdout)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    console = Console(stderr=True, soft_wrap=True)
    import jax

    import diwbench
    from diwbench.evaluation.rollout import print_slices, progress_bar

    try:
        overrides = env_overrides_for([args.policy])  # a checkpoint's own, what a controller needs
        if args.split is not None:
            overrides["split"] = args.split
        env = diwbench.make(args.task, **overrides)
        if not 0 <= args.slice < env.n_slices:
            raise ValueError(f"--slice must be in [0, {env.n_slices}) for {args.task} ({env.split}), got {args.slice}")
        policy, policy_info = parse_policy(args.policy, env)
    except ValueError as err:
        console.print(f"[red]diwbench run: {err}[/red]")
        return 2
    key = jax.random.PRNGKey(args.seed)
    limit = args.max_steps or env.episode_limit
    if args.video and not args.video.endswith((".mp4", ".gif")):
        console.print(f"[red]diwbench run: --video {args.video}: expected a .mp4 or .gif file name[/red]")
        return 2
    log = None
    if args.log is not None:
        from diwbench.recording.simulated import SimulatedLog, log_fields
        from diwbench.recording.writer import LogExistsError, default_log_path

        if args.log and not args.log.endswith(".mcap"):
            console.print(f"[red]diwbench run: --log {args.log}: expected a .mcap file name[/red]")
            return 2
        path = args.log or str(default_log_path(f"{args.task}-slice{args.slice}-s{args.seed}"))
        try:
            log = SimulatedLog(path, env, args.slice, task=args.task, seed=args.seed, policy=args.policy,
                               env_overrides=overrides, overwrite=args.force)
        except LogExistsError as err:
            console.print(f"[red]diwbench run: --log {err}[/red]")
            return 2
    try:
        with _sigterm_raises(), (log or contextlib.nullcontext()), progress_bar(console, limit, 1) as on_chunk:
            res = print_slices(env, policy, [args.slice], key, max_steps=limit, keep_deposit=True,
                               record=bool(args.video), on_chunk=on_chunk,
                               per_step=log_fields if log else None, on_steps=log.on_steps if log else None)
            steps_logged = log.finish(res) if log else None
    except (KeyboardInterrupt, Terminated) as err:
        why = "interrupted (Ctrl-C)" if isinstance(err, KeyboardInterrupt) else str(err)
        kept = f"; the log {log.writer.path} holds the {log.steps} steps done, with a summary saying so" if log else ""
        console.print(f"[yellow]diwbench run: {why}{kept}[/yellow]")
        return 130 if isinstance(err, KeyboardInterrupt) else 143
    summary = {
        "task": args.task, "slice": args.slice, "slice_name": env.slices.names[args.slice] if env.slices.names else "",
        "split": env.split, "seed": args.seed, **policy_info,
        **{k: float(res[k][0]) for k in ("average_offset_mm", "under_mm", "over_mm")},
        "steps": int(res["steps"][0]), "finished": bool(res["done"][0]),
        "device": f"{jax.devices()[0].platform}",
    }
    if env.task == "infill":
        summary["height_std_um"] = float(res["height_std_um"][0])
    if args.png:
        from diwbench.viz import plot_print

        plot_print(res["target"][0], res["deposit"][0], env, res["nozzle_xyz"][0], args.png,
                   title=f"{args.task} slice {args.slice}, {args.policy}: offset {summary['average_offset_mm']:.3f} mm")
        summary["png"] = args.png
    if args.video:
        from diwbench.viz import write_video

        try:
            write_video(env, res, 0, args.video)
        except (ValueError, RuntimeError) as err:
            console.print(f"[red]diwbench run: --video: {err}[/red]")
            return 2
        summary["video"] = args.video
    if log:
        summary["log_steps"] = steps_logged
        summary["log"] = log.writer.path
    if args.json and args.json != "-":
        write_json(args.json, summary)
    if args.json == "-":
        print(json.dumps(summary, indent=2))
    else:
        extra = f", height std {summary['height_std_um']:.1f} um" if "height_std_um" in summary else ""
        console.print(
            f"{args.task} slice {args.slice} with {args.policy}: average offset {summary['average_offset_mm']:.4f} mm "
            f"(under {summary['under_mm']:.4f}, over {summary['over_mm']:.4f}){extra}, {summary['steps']} steps"
            + ("" if summary["finished"] else " [yellow](not finished within the step limit)[/yellow]")
        )
    return 0
