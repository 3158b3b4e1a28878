"""`diwbench run`: print one slice of a task with a policy and report the paper's metrics.

    diwbench run --task Outline-v0 --policy baseline --slice 3 --png out/run.png --json
    diwbench run --task Outline-Noisy-v0 --policy constant:1.2,0.05 --slice 0 --video out/run.mp4
    diwbench run --task Outline-Noisy-v0 --policy runs/ppo/ --slice 0     # a PPO checkpoint
    diwbench run --task Outline-Tiny-Noisy-v0 --slice 0 --log logs/print.mcap   # log it (MCAP), see diwbench replay

POLICY: a controller by name (`diwbench.control.spec`): `baseline` (the calibrated path planner),
`constant:SPEED_MM_S,OFFSET_MM`, `width-feedback[:GAIN]`, `width-integral[:GAIN]`,
`width-integral-path[:GAIN]`, `flow-estimate[:GAIN]`, a PPO run directory or a policy bundle. The
env is made with the overrides a checkpoint was trained with (`--env` of its run) and those the
controller needs.
"""

from __future__ import annotations

import argparse
import json

from diwbench.control.spec import POLICY_HELP, env_overrides_for, parse_policy
from diwbench.jsonio import write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, help="task id (`diwbench tasks` lists them)")
    parser.add_argument("--policy", default="baseline", help=POLICY_HELP)
    parser.add_argument("--slice", type=int, default=0, help="index of the slice in the task's split (default 0)")
    parser.add_argument("--split", default=None, help="override the task's split (train, held_out, all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the flow-noise draw")
    parser.add_argument("--max-steps", type=int, default=None, help="step limit (default: the task's episode_limit)")
    parser.add_argument("--png", metavar="OUT", help="write target / deposit / under (blue) and over (red) here")
    parser.add_argument("--video", metavar="OUT", help="write a video of the print (.mp4 or .gif)")
    parser.add_argument("--log", metavar="OUT.mcap",
                        help="write the print as a print log (MCAP: every step's command, nozzle, flow and view; "
                             "docs/log_format.md)")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE",
                        help="write the metrics as JSON to FILE (no FILE: to stdout)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    console = Console(stderr=True)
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
    if args.log and not args.log.endswith(".mcap"):
        console.print(f"[red]diwbench run: --log {args.log}: expected a .mcap file name[/red]")
        return 2
    per_step = None
    if args.log:
        from diwbench.recording.simulated import log_fields as per_step
    with progress_bar(console, limit, 1) as on_chunk:
        res = print_slices(env, policy, [args.slice], key, max_steps=limit, keep_deposit=True, record=bool(args.video),
                           on_chunk=on_chunk, per_step=per_step)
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
    if args.log:
        from diwbench.recording.simulated import write_simulated_log

        summary["log_steps"] = write_simulated_log(args.log, env, res, 0, task=args.task, seed=args.seed,
                                                   policy=args.policy, env_overrides=overrides)
        summary["log"] = args.log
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
