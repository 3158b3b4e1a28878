"""A printer's reference: the simulator calibrated to prints believed nominal, before a print is
explained against it.

    ref = calibrate([read_print_log(p) for p in ("ref-1.mcap", "ref-2.mcap")])
    ref["effects"]        # {"evaporation_per_s": 0.031}: what the printer's nominal prints need
    ref["floor_factor"]   # the floor allowance that what no effect models leaves on them
    explain_mismatch([read_print_log("print.mcap")], reference=ref)

A simulator is not the printer: its nominal replay of a print that went as planned leaves a
residual above the replays' own chance (the bead's shape, how it settles), and part of that
difference looks like an effect of the library (on the blind printer model's outlines, like
evaporation). Explained against the bare simulator, a print's effect then has to stand out of
that difference to be named. Reference prints measure it: prints of the same printer, ink and
task (other slices, other speeds) that the user believes went as planned (made the same day).

`calibrate` fits the library's physics effects (and pairs) to the references together, as
`explain_mismatch` does, and keeps the one that lowers their held-out residual most, if it
beats the replays' chance: its fitted values become the base that every replay of the explained
print starts from (`Replayer(base=)`, `Model(base=)`); what is then fitted is how the print
differs from the printer's nominal, and the fitted task holds the base and that difference.
The floor factor is measured on the references as well: their held-out residual left by the
base, in chance floors, times MARGIN (at least the simulator's own factor, 2), for the
printer's nominal prints scatter about it. Camera effects are left out of the base: the
references are for the printer and its ink; a camera's calibration is `diwbench camera`'s.
"""

from __future__ import annotations

from typing import Any, Callable

from diwbench.mismatch import choose as choose_lib
from diwbench.mismatch.library import LIBRARY, effect_names

MARGIN = 1.5
"""The floor factor is the references' residual left by the base (in chance floors) times this."""


def calibrate(logs, *, effects=None, batch: int | None = None, margin: float = MARGIN,
              on_progress: Callable[[str, int], None] | None = None) -> dict[str, Any]:
    """The reference of prints `logs` (PrintLogs of one task, believed nominal): {"task",
    "recordings", "effects" (the base, {param: value}; {} if no effect beats chance), "model" (its
    label or None), "residual" (the references' nominal held-out residual), "left" (what the
    base leaves), "floor" (the replays' chance floor), "floor_factor", "margin"}. effects: the
    physics effects to try (default: every physics effect of the library)."""
    from diwbench.mismatch.explain import explain_mismatch

    logs = [logs] if not isinstance(logs, (list, tuple)) else list(logs)
    if not logs:
        raise ValueError("calibrate: no reference logs given")
    if not margin >= 1.0:
        raise ValueError(f"calibrate: margin must be >= 1, got {margin}")
    names = [n for n in effect_names(effects) if not LIBRARY[n].rendered]
    if not names:
        raise ValueError(f"calibrate: no physics effect among {effects} (camera effects are not a printer's reference)")
    # floor factor 1: fit whatever stands above the chance floor itself
    res = explain_mismatch(logs, effects=names, floor_factor=1.0, batch=batch, on_progress=on_progress)
    nom = res["nominal"]
    beat = [c for c in res["candidates"] if c.get("beats_chance")]
    best = min(beat, key=lambda c: c["heldout"]) if beat else None
    left = best["heldout"] if best is not None else nom["residual"]
    factor = max(choose_lib.FLOOR_FACTOR["simulation"], margin * left / max(nom["floor"], 1e-30))
    return {"task": res["task"], "recordings": res["recordings"], "slices": res["slices"],
            "effects": {k: float(v) for k, v in (best["params"] if best is not None else {}).items()},
            "model": best["label"] if best is not None else None, "residual": nom["residual"], "left": float(left),
            "floor": nom["floor"], "floor_factor": float(factor), "margin": float(margin),
            "improvement": float(1.0 - left / max(nom["residual"], 1e-30)), "replays": res["replays"],
            "wall_s": res["wall_s"]}


def check_reference(ref: dict[str, Any], task: str) -> dict[str, Any]:
    """`ref` if it is a reference (`calibrate`) of `task`; ValueError naming what is wrong."""
    if not isinstance(ref, dict) or not {"effects", "floor_factor", "task"} <= set(ref):
        raise ValueError("reference: expected calibrate()'s result (a dict with task, effects and floor_factor), "
                         f"got {type(ref).__name__}")
    if ref["task"] != task:
        raise ValueError(f"reference: its prints are of task {ref['task']!r} ({', '.join(map(str, ref['recordings']))}),"
                         f" the explained recordings of {task!r}; references must be prints of the same task")
    bad = [p for p in ref["effects"] if not any(p in e.params for e in LIBRARY.values())]
    if bad:
        raise ValueError(f"reference: unknown effect parameters {bad}")
    return ref


def relative_to(params: dict[str, float], ci: dict[str, float], base: dict[str, float]):
    """(change, its ci): fitted totals `params` as a change from the base: a factor (off 1:
    flow_gain, spreading_factor, camera_gain) divided by the base's, any other parameter less
    the base's; parameters the base does not hold unchanged."""
    from diwbench.envs.effects import PARAMS

    out, out_ci = {}, {}
    for p, v in params.items():
        if p not in base:
            out[p], out_ci[p] = v, ci.get(p)
        elif PARAMS[p][0] == 1.0:
            out[p], out_ci[p] = v / base[p], (ci[p] / abs(base[p]) if p in ci else None)
        else:
            out[p], out_ci[p] = v - base[p] + PARAMS[p][0], ci.get(p)
    return out, {k: v for k, v in out_ci.items() if v is not None}
