"""Which model to name: the simplest whose held-out improvement beats the replays' chance and
whose held-out residual reaches the floor that chance sets; "none" when the nominal replay is at
that floor already, "unexplained" when no model of the library gets there.

The chance is measured, not assumed: the print replayed with the particles' chance redrawn
(`Column.chance`) gives the floor, the residual between two replays of the same physics
(F: what a model that is exactly right leaves), and the spread of the nominal's own residual
from one draw to the next (sd). A model of held-out residual R (every step held out once,
`diwbench.mismatch.fit`) against the nominal's R0:

- beats chance: R0 - R > Z_CHANCE sd and R0 - R > MIN_IMPROVEMENT R0 (a pair: below the best
  single model by Z_CHANCE sd and by PAIR_IMPROVEMENT of its residual as well: a second effect
  must explain a good share of what the first leaves, not just some of the model error);
- reaches the floor: R <= f max(F, F_m), F_m the floor measured at the model's own fitted
  values (more material, more chance), f the floor factor of the recordings' source (FLOOR_FACTOR): 2 for
  logs the simulator made, whose physics it can match exactly; for a printer's, an allowance
  for what no effect models, the simulator not being the printer. The printer's default was
  measured on the blind printer model (`diwbench.mismatch.blind`): its prints without any
  effect leave 16 to 23 times the chance floor against the simulator, and 9 to 32 once the
  right effect is fitted on prints with one (development prints, seeds apart from the
  benchmark's). A printer of one's own has its own: the nominal
  residual in floors (`nominal.residual / nominal.floor`) of a print believed nominal, with a
  margin, is the value to pass (`--floor-factor`).

The nominal replay reaches the floor already (R0 <= f F): nothing to explain.

Among the models that qualify, those within TIE_Z sd of the lowest residual fit equally well;
of these, the one whose predicted change best matches the observed signature
(`locate.signature_similarity`) is named; where two match within SIMILARITY_TIE, the simpler one,
and between equally simple ones the one first in the library (flow effects first, the commonest:
a flow gain and a raised bed both widen an outline's bead, and its coverage view cannot tell them
apart).
"""

from __future__ import annotations

from typing import Any

from diwbench.mismatch.library import LIBRARY

FLOOR_FACTOR = {"simulation": 2.0, "printer": 30.0}
"""The floor factor by the logs' source (metadata "source")."""
Z_CHANCE = 3.0
MIN_IMPROVEMENT = 0.10
PAIR_IMPROVEMENT = 0.20
TIE_Z = 2.0
SIMILARITY_TIE = 0.05


def floor_factor_for(sources) -> float:
    """The floor factor of a set of logs by their sources: a printer's if any is one (or the
    source is unknown)."""
    sources = set(sources)
    return FLOOR_FACTOR["simulation"] if sources == {"simulation"} else FLOOR_FACTOR["printer"]


def nothing_to_explain(r0: float, floor: float, floor_factor: float) -> bool:
    """The nominal replay reproduces the recording to the replays' chance."""
    return r0 <= floor_factor * floor


def qualify(cand: dict[str, Any], r0: float, sd: float, floor: float, best_single: float | None = None,
            floor_factor: float = FLOOR_FACTOR["simulation"]) -> dict:
    """The tests of one candidate (dict with "heldout" and, where measured, "floor"): its
    "beats_chance" and "reaches_floor" (added to it and returned)."""
    r = cand["heldout"]
    gain = r0 - r
    beats = gain > Z_CHANCE * sd and gain > MIN_IMPROVEMENT * r0
    if best_single is not None:
        beats = beats and best_single - r > Z_CHANCE * sd and r < (1.0 - PAIR_IMPROVEMENT) * best_single
    f = max(cand.get("floor") or 0.0, floor)
    cand["beats_chance"] = bool(beats)
    cand["reaches_floor"] = bool(r <= floor_factor * f)
    cand["floor_threshold"] = floor_factor * f
    return cand


def pick(cands: list[dict[str, Any]], sd: float) -> dict[str, Any] | None:
    """The named one among qualified candidates (module docstring), or None."""
    ok = [c for c in cands if c["beats_chance"] and c["reaches_floor"]]
    if not ok:
        return None
    best = min(c["heldout"] for c in ok)
    ties = [c for c in ok if c["heldout"] - best <= TIE_Z * sd]
    top = max(c["signature_similarity"] for c in ties)
    close = [c for c in ties if top - c["signature_similarity"] <= SIMILARITY_TIE]
    order = {n: i for i, n in enumerate(LIBRARY)}
    return min(close, key=lambda c: (len(c["names"]), c["n_params"], sorted(order.get(n, len(order)) for n in c["names"])))
