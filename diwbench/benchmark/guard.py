"""No tuning on the test set: training refuses an environment whose slices include any slice of
a held-out suite, found by content digest (so a copy of a suite's mesh under another name, or
the same shape rebuilt, is caught as well)."""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def held_out_digests() -> dict[str, tuple[str, str]]:
    """{slice digest: (suite id, slice id)} of every shipped held-out suite."""
    from diwbench.benchmark.suites import load_suite, suite_names

    out = {}
    for name in suite_names():
        suite = load_suite(name)
        if suite.held_out:
            for s in suite.slices:
                out.setdefault(s.digest, (suite.id, s.id))
    return out


def held_out_slices(batch) -> list[tuple[str, str, str]]:
    """(slice name in the batch, suite id, suite slice id) of each slice of a SliceBatch that
    is a slice of a held-out suite."""
    from diwbench.data.digest import batch_digests

    frozen = held_out_digests()
    return [(name, *frozen[d]) for name, d in zip(batch.names or [""] * batch.n_slices, batch_digests(batch))
            if d in frozen]


def refuse_held_out(env, what: str = "training") -> None:
    """ValueError if `env` (a diwbench print env) would train on held-out slices; nothing for
    an env without slices."""
    from diwbench.data.batch import SliceBatch

    batch = getattr(env, "slices", None)
    if not isinstance(batch, SliceBatch):
        return
    found = held_out_slices(batch)
    if found:
        suites = sorted({suite for _, suite, _ in found})
        names = ", ".join(name for name, _, _ in found[:3]) + (" ..." if len(found) > 3 else "")
        raise ValueError(f"{what} refused: {len(found)} of the env's {batch.n_slices} slices belong to the held-out "
                         f"suite(s) {', '.join(suites)} ({names}); train on the train split of the procedural "
                         f"dataset (the tasks' default), never on a split or dataset the benchmark scores on")
