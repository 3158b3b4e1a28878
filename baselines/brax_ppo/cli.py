"""The command line of the PPO baseline: `python -m baselines.brax_ppo [train|eval|export] ...`
(train is the default subcommand); `diwbench train` is the same as `... train`."""

from __future__ import annotations

import argparse
import os
import sys

from diwbench.cli.arguments import env_override, floats, ints
from diwbench.jsonio import add_json_argument, emit_json

HELP = "train the PPO baseline on a task (python -m baselines.brax_ppo; `eval` and `export` there too)"
"""The line `diwbench --help` shows for `diwbench train` (entry point group diwbench.commands)."""


def _positive_or_none(value: float | None) -> float | None:
    """A command-line value where <= 0 means "off" (None)."""
    return value if value is not None and value > 0 else None


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `train` (and of `diwbench train`)."""
    from baselines.brax_ppo.config import ACTION_CENTERS, PPOConfig
    from diwbench import distributed

    d = PPOConfig(task="")
    parser.add_argument("--task", help="task id, e.g. Outline-Noisy-v0 (required unless --resume)")
    parser.add_argument("--num-timesteps", type=int, default=d.num_timesteps, help="environment steps (default 4e6)")
    parser.add_argument("--num-envs", type=int, default=d.num_envs, help="parallel envs, divisible by the device count")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--out", default=None, help="run directory (default runs/<task>-s<seed>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    add_json_argument(parser, "the run's summary")
    parser.add_argument("--learning-rate", type=float, default=d.learning_rate, help="initial, annealed linearly to 0")
    parser.add_argument("--entropy-cost", type=float, default=d.entropy_cost, help="initial, annealed linearly to 0")
    parser.add_argument("--discounting", type=float, default=d.discounting)
    parser.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
    parser.add_argument("--clipping-epsilon", type=float, default=d.clipping_epsilon)
    parser.add_argument("--unroll-length", type=int, default=d.unroll_length)
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--num-minibatches", type=int, default=d.num_minibatches)
    parser.add_argument("--num-updates-per-batch", type=int, default=d.num_updates_per_batch)
    parser.add_argument("--max-grad-norm", type=float, default=d.max_grad_norm, help="<= 0: no clipping")
    parser.add_argument("--anneal-segments", type=int, default=d.anneal_segments,
                   help="training calls over which the entropy cost steps down (default 10)")
    parser.add_argument("--epochs-per-segment", type=int, default=d.epochs_per_segment,
                   help="checkpoints per segment (default 1)")
    parser.add_argument("--num-eval-envs", type=int, default=d.num_eval_envs,
                   help="> 0: also run Brax's deterministic evaluator with this many envs per epoch")
    parser.add_argument("--conv-channels", type=ints, default=d.conv_channels, help="e.g. 32,64,64")
    parser.add_argument("--conv-kernels", type=ints, default=d.conv_kernels, help="e.g. 8,4,3")
    parser.add_argument("--conv-strides", type=ints, default=d.conv_strides, help="e.g. 4,2,1")
    parser.add_argument("--hidden", type=ints, default=d.hidden_sizes, help="dense layer sizes, e.g. 512")
    parser.add_argument("--action-distribution", default=d.action_distribution, choices=["normal", "tanh_normal"],
                   help="Gaussian clipped by the env, state-independent std (default), or Brax's tanh-normal")
    parser.add_argument("--init-action-std", type=float, default=d.init_action_std,
                   help="initial std of the 'normal' policy's actions in [-1, 1] (default 0.3)")
    parser.add_argument("--policy-init-scale", type=float, default=d.policy_init_scale,
                   help="gain of the action head's orthogonal init (default 0.01, near-zero initial actions); "
                        "<= 0: Brax's lecun_uniform")
    parser.add_argument("--action-mean-clip", type=float, default=d.action_mean_clip,
                   help="bound of the Gaussian policy's mean, soft-saturated (default 1); <= 0: unbounded")
    parser.add_argument("--action-center", default=d.action_center, choices=list(ACTION_CENTERS),
                   help="actions are corrections to the calibrated path planner's (default), to the flow-estimate "
                        "law's (baselines.flow_estimate; needs its --env overrides) or absolute (zero)")
    parser.add_argument("--center-speed-factor", type=float, default=d.center_speed_factor, metavar="F",
                   help="with --action-center path_planner or flow_estimate: centre the actions on F x the "
                        "planner's calibrated speed (default 1; in [0.5, 1.5])")
    parser.add_argument("--action-scale", type=floats, default=d.action_scale, metavar="S_SPEED,S_OFFSET",
                   help="reach of the policy's action per channel, in [0, 1] (default 1,1); 1,0: speed only, "
                        "the offset stays on the planned path; 0,1: offset only, the speed stays the centre's")
    parser.add_argument("--env", type=env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="an override for diwbench.make (JSON value), repeatable")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    distributed.add_arguments(parser)


def add_eval_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="run dir, checkpoints dir, a checkpoint step dir or a policy bundle")
    parser.add_argument("--split", default="heldout", help="heldout (default), train or all")
    parser.add_argument("--task", help="task id (default: the run's)")
    parser.add_argument("--slices", type=int, help="evaluate only the first N slices of the split")
    parser.add_argument("--seed", type=int, default=0, help="seed of the flow-noise draws")
    parser.add_argument("--baseline-speed", type=float, metavar="MM_S",
                   help="baseline at this constant speed (mm/s) instead of the calibrated path planner")
    parser.add_argument("--action-scale", type=floats, default=None, metavar="S_SPEED,S_OFFSET",
                   help="evaluate with this per-channel scale instead of the run's (1,0: the policy's speed "
                        "with the offset on the planned path; 0,1: its offset at the planner's speed)")
    add_json_argument(parser, "the evaluation")
    parser.add_argument("--png", metavar="OUT", help="bar chart of the improvement per slice")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_export_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="run dir, checkpoints dir or a checkpoint step dir")
    parser.add_argument("--out", help="bundle file to write (default <run>/policy.tar.gz)")
    add_json_argument(parser, "the summary (path, bytes, sha256, step)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m baselines.brax_ppo",
                                     description="Brax PPO baseline: train (default), eval or export")
    sub = parser.add_subparsers(dest="command")
    add_train_arguments(sub.add_parser("train", help="train a policy (the default command)"))
    add_eval_arguments(sub.add_parser("eval", help="held-out evaluation against the path-planner baseline"))
    add_export_arguments(sub.add_parser("export", help="write the last policy of a run as one file (diwbench export; diwbench.control.bundle)"))
    return parser


def parse_args(argv: list[str]) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    """Parse the command line; `train` is the subcommand when none is named."""
    argv = list(argv)
    if not argv or argv[0] not in ("train", "eval", "export", "-h", "--help"):
        argv = ["train"] + argv
    parser = build_parser()
    return parser, parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    parser, args = parse_args(sys.argv[1:] if argv is None else argv)
    runner = {"eval": run_eval, "export": run_export}.get(args.command, run_train)
    return runner(args, parser.prog)


def _guarded(fn):
    """`fn(args, prog)` with a ValueError (bad arguments, checked before any training) printed
    as `prog: error: ...` and exit status 2, not a traceback."""
    def run(args: argparse.Namespace, prog: str = "diwbench train") -> int:
        try:
            return fn(args, prog)
        except ValueError as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return 2

    run.__doc__ = fn.__doc__
    return run


@_guarded
def run_eval(args: argparse.Namespace, prog: str) -> int:
    """`eval`: the run's last policy against the path planner (baselines.brax_ppo.evaluate)."""
    from rich.console import Console

    from baselines.brax_ppo.evaluate import evaluate
    from diwbench.evaluation.stats import summary_line

    baseline_fn = None
    if args.baseline_speed is not None:
        from diwbench.control.planner import constant_policy

        baseline_fn = constant_policy(args.baseline_speed, 0.0)
    result = evaluate(args.checkpoint, split=args.split, task=args.task, max_slices=args.slices,
                      seed=args.seed, png=args.png, baseline_fn=baseline_fn, progress=not args.no_progress,
                      action_scale=args.action_scale)
    Console(stderr=True).print(f"{result['task']} {result['split']}, PPO step {result['checkpoint_step']:,} vs the "
                               f"path planner: " + summary_line(result["average_offset"]))
    emit_json(args.json, result)
    return 0


@_guarded
def run_export(args: argparse.Namespace, prog: str) -> int:
    """`export`: the run's last policy as a bundle (diwbench.control.checkpoint.export)."""
    from diwbench.control.checkpoint import export

    result = export(args.checkpoint, args.out)
    print(f"wrote {result['bundle']} ({result['bytes']:,} bytes, step {result['step']:,})", file=sys.stderr)
    emit_json(args.json, result)
    return 0


@_guarded
def run_train(args: argparse.Namespace, prog: str) -> int:
    """`train`: a PPO run (baselines.brax_ppo.train)."""
    from baselines.brax_ppo.config import PPOConfig
    from baselines.brax_ppo.train import train
    from diwbench import distributed

    distributed.initialize(args.coordinator, args.num_processes, args.process_id)  # before any JAX work
    if not args.task and not args.resume:
        raise ValueError("--task is required (unless --resume)")
    if args.resume and not args.out:
        raise ValueError("--resume needs --out, the run directory to continue")
    out = args.out or os.path.join("runs", f"{args.task}-s{args.seed}")
    cfg = PPOConfig(
        task=args.task or "", num_timesteps=args.num_timesteps, num_envs=args.num_envs, seed=args.seed,
        learning_rate=args.learning_rate, entropy_cost=args.entropy_cost, discounting=args.discounting,
        gae_lambda=args.gae_lambda, clipping_epsilon=args.clipping_epsilon, unroll_length=args.unroll_length,
        batch_size=args.batch_size, num_minibatches=args.num_minibatches,
        num_updates_per_batch=args.num_updates_per_batch,
        max_grad_norm=_positive_or_none(args.max_grad_norm),
        anneal_segments=args.anneal_segments, epochs_per_segment=args.epochs_per_segment,
        num_eval_envs=args.num_eval_envs, conv_channels=args.conv_channels, conv_kernels=args.conv_kernels,
        conv_strides=args.conv_strides, hidden_sizes=args.hidden, init_action_std=args.init_action_std,
        action_distribution=args.action_distribution, env_overrides=dict(args.env or []),
        policy_init_scale=_positive_or_none(args.policy_init_scale),
        action_center=args.action_center, center_speed_factor=args.center_speed_factor,
        action_mean_clip=_positive_or_none(args.action_mean_clip),
        action_scale=args.action_scale,
    )
    result = train(cfg, out, resume=args.resume, progress=not args.no_progress)
    print(f"trained {result['steps_this_call']:,} steps in {result['wall_s']:.0f} s; run {result['out']}, "
          f"checkpoint step {result['checkpoint_step']:,}", file=sys.stderr)
    emit_json(args.json, result)
    return 0


# `diwbench train`: the plugin interface of diwbench.cli (entry point group diwbench.commands)
add_arguments = add_train_arguments
run = run_train


if __name__ == "__main__":
    raise SystemExit(main())
