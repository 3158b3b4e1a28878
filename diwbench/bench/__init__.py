"""Benchmarks: `python -m diwbench.bench NAME [--json OUT] ...`, each printing JSON.

Each benchmark lives in its own module (`diwbench.bench.sim`, `diwbench.bench.slice`, ...)
defining `add_arguments(parser)` and `run(args) -> dict`.
"""

BENCHMARKS: dict[str, tuple[str, str]] = {
    "sim": ("diwbench.bench.sim", "substeps/s of the deposition simulator over pool and batch sizes"),
    "slice": ("diwbench.bench.slice", "slicing time per slice"),
}
