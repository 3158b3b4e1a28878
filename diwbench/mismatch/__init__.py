"""The mismatch tool: where recorded prints and the simulator differ, which physics the simulator
leaves out, fitted and proven on held-out data (docs/mismatch.md; `diwbench mismatch`).

    from diwbench.mismatch import explain_mismatch, summary
    out = explain_mismatch([read_print_log("logs/print.mcap")])
    out["verdict"], out["named"], out["model"]

Parts, a file per idea: `recordings` (logs made ready), `replay` (batched replays under effects),
`render` (camera effects without replaying), `locate` (where, by step, bed region and
signature), `library` (the effects, each an explicit term of the simulator:
`diwbench.envs.effects`), `fit` (least squares, held-out halves, intervals), `choose` (chance,
floor and the verdict), `explain` (the stages), `report` and `plots` (the outputs, the fitted
task), `known` (simulated recordings of known physics), `blind` (an independent printer
model, sealed cases and their scorer: `diwbench bench mismatch`).
"""

from diwbench.mismatch.explain import explain_mismatch, summary

__all__ = ["explain_mismatch", "summary"]
