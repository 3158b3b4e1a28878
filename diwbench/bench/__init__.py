"""Benchmarks: `diwbench bench NAME [--json [FILE]] ...` (or `python -m diwbench.bench`), each
printing JSON.

Each benchmark lives in its own module (`diwbench.bench.sim`, `diwbench.bench.slice`, ...)
defining `add_arguments(parser)` and `run(args) -> dict`.
"""

BENCHMARKS: dict[str, tuple[str, str]] = {
    "sim": ("diwbench.bench.sim", "substeps/s of the deposition simulator over pool and batch sizes"),
    "slice": ("diwbench.bench.slice", "slicing time per slice"),
    "env": ("diwbench.bench.env", "control steps/s of a task's environment (observations, rewards, resets)"),
    "evaluate": ("diwbench.bench.evaluate", "wall time of scoring a policy on a benchmark suite (compile included)"),
    "policy": ("diwbench.bench.policy", "latency (p50/p99 ms) of a trained PPO policy on one observation"),
    "closed-loop": ("diwbench.bench.closed_loop",
                    "latency of one closed-loop step, frame to command, per stage (rectify, ink, observe, policy, command)"),
    "mismatch": ("diwbench.bench.mismatch", "the mismatch tool tested blind: confusion table, parameter errors, wall times"),
}
