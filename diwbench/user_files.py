"""Where commands write what a user makes (calibrations, noise fits), and the guard that keeps
them off the files the package ships: those are the benchmark's frozen, versioned data."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def user_cache_dir() -> Path:
    """The folder for a user's own calibrations and fits: $DIWBENCH_CACHE, else
    $XDG_CACHE_HOME/diwbench, else ~/.cache/diwbench (not created here)."""
    if os.environ.get("DIWBENCH_CACHE"):
        return Path(os.environ["DIWBENCH_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "diwbench"


def is_shipped(path: str | os.PathLike) -> bool:
    """True if `path` lies inside the installed diwbench package (shipped data)."""
    try:
        Path(path).expanduser().resolve().relative_to(PACKAGE_DIR)
    except ValueError:
        return False
    return True


def writable_output(path: str | os.PathLike, what: str, option: str = "--out") -> Path:
    """`path` as a Path, ready to write `what` to; ValueError naming `option` if it is a file the
    package ships (the benchmark's frozen data is never rewritten by a command)."""
    p = Path(path).expanduser()
    if is_shipped(p):
        raise ValueError(f"{option} {p}: that is the {what} shipped with diwbench, frozen data of the benchmark "
                         f"that commands never rewrite; write to another file (default: under {user_cache_dir()})")
    return p
