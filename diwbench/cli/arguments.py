"""Argument types and option groups that several commands share, so that each option reads
and errs the same way everywhere."""

from __future__ import annotations

import argparse
import math
from typing import Any


def nonnegative_int(text: str) -> int:
    """argparse type: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _finite(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = _finite(text, "a finite number > 0")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = _finite(text, "a finite number >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def ints(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated integers, e.g. 0,1,2,3,4."""
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, e.g. 0,1,2; got {text!r}") from None


def floats(text: str) -> tuple[float, ...]:
    """argparse type: comma-separated numbers, e.g. 1,0."""
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, e.g. 1,0; got {text!r}") from None


def env_override(text: str) -> tuple[str, Any]:
    """argparse type: a `diwbench.make` override KEY=VALUE (VALUE read as JSON, else a string)."""
    from diwbench.registry import parse_override

    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_env_argument(parser: argparse.ArgumentParser, default_help: str = "") -> None:
    """The repeatable `--env KEY=VALUE` option (a `diwbench.make` override)."""
    parser.add_argument("--env", type=env_override, action="append", default=None, metavar="KEY=VALUE",
                        help="an override for diwbench.make (JSON value), repeatable" + default_help)


def add_paired_arguments(parser: argparse.ArgumentParser, seeds: bool = True) -> None:
    """The options every paired comparison takes: --split, --slices, --seed, --seeds (unless
    `seeds` is False), --json, --png, --no-progress (`diwbench compare`, `diwbench evaluate`,
    the studies)."""
    from diwbench.jsonio import add_json_argument

    parser.add_argument("--split", default="heldout",
                        help="heldout (default; also held_out, held-out, test), train or all")
    parser.add_argument("--slices", type=positive_int, default=None, metavar="N",
                        help="only the first N slices of the split")
    parser.add_argument("--seed", type=int, default=0, help="seed of the flow-noise draws (default 0)")
    if seeds:
        parser.add_argument("--seeds", type=ints, default=None, metavar="S,S,...",
                            help="repeat over these flow-noise seeds (replaces --seed): the count per seed and a "
                                 "pooled test")
    add_json_argument(parser)
    parser.add_argument("--png", metavar="OUT", help="bar chart of the improvement per slice (heat map with --seeds)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
