"""`diwbench bench NAME`: the benchmarks of `diwbench.bench` (also `python -m diwbench.bench NAME`),
each printing its result as JSON.

    diwbench bench sim --json out/bench_sim.json
    diwbench bench env --task Outline-Noisy-v0 --envs 4 --unroll 4
"""

from __future__ import annotations

import argparse

from diwbench.bench import BENCHMARKS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=list(BENCHMARKS), help="; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items()))
    parser.add_argument("options", nargs=argparse.REMAINDER, help="the benchmark's options (`diwbench bench NAME --help`)")


def run(args: argparse.Namespace) -> int:
    from diwbench.bench.__main__ import main

    return main([args.name, *args.options])
