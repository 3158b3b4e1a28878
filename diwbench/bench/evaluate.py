"""`diwbench bench evaluate`: how long scoring a policy on a suite takes, compile included: the
planner and the policy paired over the draws in one batch (`diwbench.benchmark.submission`),
timed from the call to the record (wall), with the slices' build (or cache load) and the
prints' loop apart, and the process's CPU time."""

from __future__ import annotations

import argparse
import os
import time

from diwbench.bench.common import device_info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diwbench.cli.arguments import ints

    parser.add_argument("--task", default="Outline-Noisy-v1")
    parser.add_argument("--suite", default="thingi10k")
    parser.add_argument("--policy", action="append", default=None,
                        help="POLICY strings, repeatable (default: flow-oracle, a policy that costs nothing to run)")
    parser.add_argument("--draws", type=ints, default=(0, 1, 2, 3, 4))
    parser.add_argument("--slices", type=int, default=None, help="only the first N slices")
    parser.add_argument("--data", default=None, help="where the suite's meshes are")


def run(args: argparse.Namespace) -> dict:
    from diwbench.benchmark.submission import evaluate_group

    policies = args.policy or ["flow-oracle"]
    t0, c0 = time.perf_counter(), os.times()
    records = evaluate_group(policies, args.task, args.suite, args.draws, args.data, None, args.slices, progress=False)
    wall, c1 = time.perf_counter() - t0, os.times()
    r = records[0]
    return {"benchmark": "evaluate", **device_info(), "task": args.task, "suite": r["suite"]["id"],
            "policies": policies, "slices": r["suite"]["n_slices"], "draws": len(r["draws"]),
            "envs": r["batch"]["envs"], "wall_s": wall, "build_s": r["build_s"], "prints_s": r["wall_s"],
            "cpu_s": (c1.user - c0.user) + (c1.system - c0.system),
            "scores_um": {rec["policy"]["spec"]: 1000 * rec["score"]["score"] for rec in records}}
