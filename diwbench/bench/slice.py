"""`python -m diwbench.bench slice`: slicing time per slice, in total and per stage.

Procedural shapes (the embedded default, every family) always; the paper's meshes with
their slice table when the shared reference folder is present. Per slice the time is the
median of --repeats runs (`time_call`); stage times (load, section, place, paths, thin,
raster) are means over those runs. Mesh slices are timed with the mesh already loaded
(their load time is reported separately, once per mesh file).
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

from diwbench.bench.common import device_info, time_call


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n-procedural", type=int, default=36, help="procedural shapes to time (default 36: 3 per family)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per slice, median taken (default 3)")
    parser.add_argument("--resolution", type=int, default=512, help="image side in pixels (default 512)")
    parser.add_argument("--no-paper", action="store_true", help="skip the paper meshes even when present")
    parser.add_argument("--max-paper", type=int, default=None, help="time at most this many paper slices")


def _time_specs(specs, cfg, repeats: int, cache: dict | None = None) -> dict[str, Any]:
    from diwbench.data.specs import build_slice
    from diwbench.geometry.errors import SliceError

    per_slice, stages, skipped = [], {}, {}
    for spec in specs:
        runs: list[dict] = []

        def once(spec=spec, runs=runs):
            runs.append(build_slice(spec, cfg, cache).timings)

        try:
            build_slice(spec, cfg, cache)  # warm (and fill the mesh cache)
            sec = time_call(once, repeats)
        except SliceError as exc:
            skipped[exc.reason] = skipped.get(exc.reason, 0) + 1
            continue
        per_slice.append(sec)
        for t in runs:
            for k, v in t.items():
                if k == "load" and cache is not None:
                    continue  # cached mesh: load time is reported per mesh instead
                stages.setdefault(k, []).append(v)
    ms = [1000.0 * s for s in per_slice]
    return {
        "n_slices": len(ms),
        "skipped": skipped,
        "mean_ms": round(statistics.fmean(ms), 3) if ms else None,
        "median_ms": round(statistics.median(ms), 3) if ms else None,
        "max_ms": round(max(ms), 3) if ms else None,
        "stages_mean_ms": {k: round(1000.0 * statistics.fmean(v), 3) for k, v in stages.items()},
        "stages_median_ms": {k: round(1000.0 * statistics.median(v), 3) for k, v in stages.items()},
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    from diwbench.data.dataset import procedural_specs
    from diwbench.data.paper import paper_dataset, shared_data_dir
    from diwbench.geometry.config import SliceConfig
    from diwbench.geometry.mesh_io import load_mesh, normalise_mesh

    cfg = SliceConfig(resolution=args.resolution)
    out: dict[str, Any] = {"benchmark": "slice", **device_info(), "config": cfg.to_dict(), "repeats": args.repeats}
    t0 = time.perf_counter()
    out["procedural"] = _time_specs(procedural_specs(args.n_procedural, seed=0), cfg, args.repeats)
    data = None if args.no_paper else shared_data_dir()
    if data is not None:
        ds = paper_dataset(data)
        specs = [s for s in ds.specs if s.path is not None][: args.max_paper]
        load_ms = []
        cache: dict = {}
        for path in dict.fromkeys(s.path for s in specs):
            t = time.perf_counter()
            mesh = normalise_mesh(load_mesh(path), cfg.mesh_volume_mm, (0.0, 0.0, 0.0), name=path)
            load_ms.append(1000.0 * (time.perf_counter() - t))
            cache[(path, (0.0, 0.0, 0.0), cfg.mesh_volume_mm)] = mesh
        res = _time_specs(specs, cfg, args.repeats, cache)
        res["meshes"] = len(load_ms)
        res["load_mean_ms_per_mesh"] = round(statistics.fmean(load_ms), 3) if load_ms else None
        res["rows_without_mesh"] = sum(s.path is None for s in ds.specs)
        out["paper"] = res
    else:
        out["paper"] = None
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    return out
