"""The paper's ablations of what the policy sees and does (Piovarci et al. 2022, Table 1): the
full controller against a policy without the bed, the target or the path view, and against a
velocity-only and a displacement-only one, each trained the same way and scored on the same
suite against the path planner.

    python -m studies.ablations commands --part all                  # what to run, per configuration
    python -m studies.ablations table --part observation full=runs/ablations/full/thingi10k.json \\
        no-path=runs/ablations/no-path/thingi10k.json no-target=... no-bed=... --json table.json --markdown table.md
    python -m studies.ablations histograms --task Outline-Noisy-v1 --policy runs/ablations/full/policy.tar.gz \\
        --slices 0,3,7 --png histograms.png

`commands` lists, for each configuration, the training run (`python -m baselines.brax_ppo
train`, 4M steps), its export as a policy bundle and its evaluation on the held-out suites
(`diwbench evaluate --suite`, which writes the submission records `table` reads). The
configurations differ only in one env option or PPO flag (CONFIGURATIONS): `--env
'hide_views=["path"]'` (and "target", "bed") blanks that channel of the view
(`diwbench.envs.PrintEnv`'s hide_views), `--action-scale 1,0` holds the offset on the planned
path and `--action-scale 0,1` the speed at the centre's (the calibrated planner's).

`table` pairs the records over their slices (and draws) and gives each configuration's mean and
std of the improvement over the planner, and the paired t-test of the full controller against
each ablation with Holm's correction over the family (`diwbench.evaluation.stats.
compare_configurations`), as JSON (`--json [FILE]`) and a markdown table, with the paper's
Table 1 value beside each row.

`histograms` prints exemplar slices with the planner and a policy under the same flow-noise draw
and plots their under- and over-deposition histograms (the paper's figure;
`diwbench.evaluation.plots.plot_deposition_histograms`).

Run it from the repository's root (`studies/` is not installed with the package).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from typing import Any, Sequence

import numpy as np

TASK = "Outline-Noisy-v1"
"""The task every configuration trains and is scored on (the leaderboard's outline task)."""
SUITES = ("procedural-heldout", "thingi10k")
"""The held-out suites each configuration is evaluated on."""
NUM_TIMESTEPS = 4_000_000
"""Environment steps of each training run (the project's PPO runs: about 6.5 min on one GPU)."""

CONFIGURATIONS: dict[str, dict[str, Any]] = {
    "full": {"flags": [], "what": "the full controller: the bed, target and path views, speed and offset"},
    "no-path": {"flags": ["--env", 'hide_views=["path"]'], "what": "the path channel of the view reads 0"},
    "no-target": {"flags": ["--env", 'hide_views=["target"]'], "what": "the target channel of the view reads 0"},
    "no-bed": {"flags": ["--env", 'hide_views=["bed"]'], "what": "the bed (deposit) channel of the view reads 0"},
    "velocity-only": {"flags": ["--action-scale", "1,0"],
                      "what": "the policy moves the speed; the offset stays on the planned path"},
    "displacement-only": {"flags": ["--action-scale", "0,1"],
                          "what": "the policy moves the offset; the speed stays at the centre's (the planner's)"},
}
"""Each configuration: its flags of `python -m baselines.brax_ppo train` beyond the shared ones,
and what it changes."""

PARTS = {"observation": ("full", "no-path", "no-target", "no-bed"),
         "action": ("full", "velocity-only", "displacement-only")}
"""The two ablation tables: the configurations of each, the full controller first."""

PAPER_TABLE1 = {"observation": {"full": 9.7, "no-path": 8.4, "no-target": 7.2, "no-bed": 5.7},
                "action": {"full": 12.7, "velocity-only": 7.5, "displacement-only": 5.6}}
"""The paper's Table 1 values of each configuration, as it reports them (its own improvement
measure and setting: they compare with this benchmark's by their order, not their value)."""


def _configurations(part: str) -> tuple[str, ...]:
    if part == "all":
        return tuple(dict.fromkeys(PARTS["observation"] + PARTS["action"]))
    if part not in PARTS:
        raise ValueError(f"part must be one of {[*PARTS, 'all']}, got {part!r}")
    return PARTS[part]


def commands(part: str = "all", task: str = TASK, suites: Sequence[str] = SUITES, runs: str = "runs/ablations",
             seed: int = 0, num_timesteps: int = NUM_TIMESTEPS) -> list[dict[str, Any]]:
    """For each configuration of `part` ("observation", "action" or "all"): its name, what it
    changes, and the command lines that train it, export its policy and evaluate it on each suite
    (writing <runs>/<name>/<suite>.json, the records `table` reads)."""
    out = []
    for name in _configurations(part):
        cfg = CONFIGURATIONS[name]
        run = f"{runs}/{name}"
        bundle = f"{run}/policy.tar.gz"
        train = ["python", "-m", "baselines.brax_ppo", "train", "--task", task, "--num-timesteps", str(num_timesteps),
                 "--seed", str(seed), "--out", run, *cfg["flags"]]
        export = ["python", "-m", "baselines.brax_ppo", "export", "--checkpoint", run, "--out", bundle]
        evaluate = {s: ["diwbench", "evaluate", "--policy", bundle, "--task", task, "--suite", s,
                        "--json", f"{run}/{s}.json"] for s in suites}
        out.append({"name": name, "what": cfg["what"], "flags": list(cfg["flags"]), "run": run, "bundle": bundle,
                    "train": shlex.join(train), "export": shlex.join(export),
                    "evaluate": {s: shlex.join(c) for s, c in evaluate.items()},
                    "records": {s: f"{run}/{s}.json" for s in suites}})
    return out


def _pairing_key(rec: dict[str, Any]) -> dict[str, Any]:
    return {"task": rec["task"]["id"], "suite": rec["suite"]["id"], "draws": list(rec["draws"]),
            "slices": [s.get("digest") for s in rec["slices"]]}


def load_configuration_records(named_files: dict[str, str]) -> dict[str, dict[str, Any]]:
    """{name: its submission record} of {name: a record file of `diwbench evaluate --json`}
    (one record per file); ValueError naming the file unless every record is of one task,
    suite, draws and slices, in one order (so that their prints pair)."""
    from diwbench.benchmark.submission import load_records

    records = {}
    for name, path in named_files.items():
        recs = load_records(path)
        if len(recs) != 1:
            raise ValueError(f"{path}: holds {len(recs)} records; give one file per configuration")
        if "slices" not in recs[0]:
            raise ValueError(f"{path}: the record has no per-slice results ('slices')")
        records[name] = recs[0]
    if not records:
        raise ValueError("no records given: pass NAME=FILE per configuration")
    first_name, first = next(iter(records.items()))
    want = _pairing_key(first)
    for name, rec in records.items():
        got = _pairing_key(rec)
        for key in want:
            if got[key] != want[key]:
                raise ValueError(f"{named_files[name]} ({name}) differs from {named_files[first_name]} ({first_name}) "
                                 f"in its {key}: the configurations must be scored on the same prints "
                                 f"({want[key] if key != 'slices' else str(len(want[key])) + ' slices'} vs "
                                 f"{got[key] if key != 'slices' else str(len(got[key])) + ' slices'})")
    return records


def improvements(record: dict[str, Any], unit: str = "slices") -> np.ndarray:
    """The record's improvement over the planner (mm): per slice, the mean over its draws
    (n_slices,) for unit "slices"; per print (n_draws, n_slices) for "prints"."""
    d = np.array([s["improvement_mm"] for s in record["slices"]], np.float64).T  # (draws, slices)
    if unit == "slices":
        return d.mean(axis=0)
    if unit == "prints":
        return d
    raise ValueError(f"unit must be 'slices' or 'prints', got {unit!r}")


def ablation_table(records: dict[str, dict[str, Any]], full: str = "full", part: str | None = None,
                   alpha: float = 0.05, alternative: str = "two-sided", unit: str = "slices") -> dict[str, Any]:
    """The Table-1 comparison of paired records ({name: record}, `load_configuration_records`):
    `compare_configurations` on their improvements (per `unit`), with the paper's value of each
    row where `part` names the table and the row's name is the paper's, and whether the
    planner's prints agree across the records (they should: the same slices and draws)."""
    from diwbench.evaluation.stats import compare_configurations

    if part is not None and part not in PARTS:
        raise ValueError(f"part must be one of {list(PARTS)} or None, got {part!r}")
    imps = {name: improvements(rec, unit) for name, rec in records.items()}
    table = compare_configurations(imps, full, alpha=alpha, alternative=alternative)
    paper = PAPER_TABLE1.get(part, {})
    for row in table["rows"]:
        row["paper"] = paper.get(row["name"])
        row["policy"] = records[row["name"]]["policy"].get("spec")
        row["env_overrides"] = records[row["name"]]["task"].get("env_overrides", {})
    ref = np.array([[s["reference_offset_mm"] for s in rec["slices"]] for rec in records.values()], np.float64)
    spread = float(np.max(np.abs(ref - ref[0]))) if ref.size else 0.0
    first = next(iter(records.values()))
    return {"part": part, "task": first["task"]["id"], "suite": first["suite"]["id"], "draws": list(first["draws"]),
            "n_slices": len(first["slices"]), "unit": unit, **table,
            "planner_prints_max_difference_mm": spread, "planner_prints_match": spread <= 1e-6}


def markdown(table: dict[str, Any]) -> str:
    """The table as markdown: each configuration's mean and std of the improvement (um), the
    full controller's lead over it, the paired t-test's p and Holm's adjusted p, the paper's value."""
    head = (f"{table['task']} on {table['suite']}: {table['n_slices']} slices x {len(table['draws'])} draws, "
            f"improvement over the planner per {table['unit'][:-1]} (um); {table['alternative']} paired t-tests "
            f"of {table['full']} against each, Holm-corrected over {table['m']} at alpha {table['alpha']:g}")
    lines = [head, "", "| configuration | mean (um) | std (um) | full minus this (um) | p | Holm p | paper (Table 1) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]

    def num(v, fmt):
        return "n/a" if v is None or not np.isfinite(v) else format(v, fmt)

    for r in table["rows"]:
        is_full = r["name"] == table["full"]
        holm_p = "" if is_full else num(r["p_holm"], ".3g") + (" (rejected)" if r["reject"] else "")
        lines.append(f"| {r['name']} | {num(1000 * r['mean_mm'], '+.1f')} | {num(1000 * r['std_mm'], '.1f')} | "
                     f"{'' if is_full else num(1000 * r['difference_mm'], '+.1f')} | "
                     f"{'' if is_full else num(r['p'], '.3g')} | {holm_p} | "
                     f"{'' if r['paper'] is None else format(r['paper'], 'g')} |")
    if not table["planner_prints_match"]:
        lines += ["", f"The planner's prints differ across the records by up to "
                      f"{1000 * table['planner_prints_max_difference_mm']:.2f} um: check they were made alike."]
    return "\n".join(lines) + "\n"


def exemplar_histograms(task: str, policy: str, slices: Sequence[int], split: str = "heldout", seed: int = 0,
                        png: str | None = None, env_overrides: dict[str, Any] | None = None,
                        console=None, progress: bool = True) -> dict[str, Any]:
    """Slices `slices` of the task's split printed by the planner and by `policy` (a POLICY
    string) under the same flow-noise draw (the episode key of slice i is fold_in(PRNGKey(seed),
    i)); per slice, both deposition distributions (`deposition.distribution`, without the
    histogram counts) and the improvement of the average offset; the histograms to `png`."""
    import jax
    from rich.console import Console

    import diwbench
    from diwbench.control.spec import env_overrides_for, parse_policy
    from diwbench.data.splits import canonical_split
    from diwbench.evaluation import deposition
    from diwbench.evaluation.paired import grouped_policy
    from diwbench.evaluation.plots import plot_deposition_histograms
    from diwbench.evaluation.rollout import episode_keys, print_slices, progress_bar

    console = console or Console(stderr=True)
    overrides = env_overrides_for(["baseline", policy], env_overrides)
    env = diwbench.make(task, **{**overrides, "split": canonical_split(split)})
    idx = np.asarray([int(i) for i in slices], np.int64)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= env.n_slices or len(set(idx.tolist())) != idx.size:
        raise ValueError(f"slices must be distinct indices in [0, {env.n_slices}) of the {split} split, got "
                         f"{idx.tolist()}")
    ref_fn, _ = parse_policy("baseline", env)
    pol_fn, info = parse_policy(policy, env)
    keys = episode_keys(jax.random.PRNGKey(seed), idx)
    with progress_bar(console, int(env.episode_limit), 2 * idx.size, enabled=progress) as on_chunk:
        res = print_slices(env, grouped_policy((ref_fn, pol_fn), idx.size), np.tile(idx, 2), jax.random.PRNGKey(seed),
                           keys=jax.numpy.concatenate([keys, keys]), keep_deposit=True, on_chunk=on_chunk)
    errors = deposition.print_errors_um(res, env)
    offset = np.asarray(res["average_offset_mm"], np.float64)
    panels, rows = [], []
    for k, i in enumerate(idx.tolist()):
        name = env.slices.names[i] if getattr(env.slices, "names", None) else f"slice {i}"
        panels.append({"name": name, "planner": errors[k], "policy": errors[idx.size + k]})
        summary = {side: {key: v for key, v in deposition.distribution(e).items() if key not in ("counts", "bin_edges_um")}
                   for side, e in (("planner", errors[k]), ("policy", errors[idx.size + k]))}
        rows.append({"slice_index": i, "name": name, "improvement_mm": float(offset[k] - offset[idx.size + k]),
                     **summary})
    if png:
        plot_deposition_histograms(panels, png, title=f"{policy} vs the planner on {task} {split}, seed {seed}")
    return {"task": task, "split": canonical_split(split), "seed": seed, "policy": {"spec": policy, **info},
            "env_overrides": overrides, "slices": rows, "png": png}


def _named_file(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected NAME=RECORD.json, got {text!r}")
    name, path = text.split("=", 1)
    return name, path


def build_parser() -> argparse.ArgumentParser:
    from diwbench.cli.arguments import env_override, ints
    from diwbench.jsonio import add_json_argument

    parser = argparse.ArgumentParser(prog="python -m studies.ablations", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("commands", help="the training, export and evaluation commands of each configuration")
    c.add_argument("--part", default="all", choices=[*PARTS, "all"])
    c.add_argument("--task", default=TASK)
    c.add_argument("--suites", default=",".join(SUITES), help="comma-separated suites (default %(default)s)")
    c.add_argument("--runs", default="runs/ablations", help="folder of the runs (default %(default)s)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--num-timesteps", type=int, default=NUM_TIMESTEPS)
    add_json_argument(c, "the commands")
    t = sub.add_parser("table", help="the Table-1 comparison of the configurations' submission records")
    t.add_argument("records", nargs="+", type=_named_file, metavar="NAME=RECORD.json",
                   help="one `diwbench evaluate --suite ... --json` record per configuration")
    t.add_argument("--full", default="full", help="the name of the full controller (default %(default)s)")
    t.add_argument("--part", choices=list(PARTS), help="which of the paper's tables (adds its values)")
    t.add_argument("--alpha", type=float, default=0.05)
    t.add_argument("--alternative", default="two-sided", choices=["two-sided", "greater"])
    t.add_argument("--unit", default="slices", choices=["slices", "prints"],
                   help="pair per slice (mean over draws; default) or per print")
    t.add_argument("--markdown", metavar="FILE", help="also write the markdown table to FILE")
    add_json_argument(t, "the table")
    h = sub.add_parser("histograms", help="deposition histograms of planner and policy on exemplar slices")
    h.add_argument("--task", default=TASK)
    h.add_argument("--policy", required=True, help="a POLICY string (a bundle, run dir, width-feedback, ...)")
    h.add_argument("--split", default="heldout")
    h.add_argument("--slices", type=ints, default=(0, 1, 2, 3), help="slice indices (default 0,1,2,3)")
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--png", help="the figure")
    h.add_argument("--env", type=env_override, action="append", default=None, metavar="KEY=VALUE")
    h.add_argument("--no-progress", action="store_true")
    add_json_argument(h, "the per-slice distributions")
    return parser


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    from diwbench.jsonio import emit_json

    args = build_parser().parse_args(argv)
    console = Console(stderr=True)
    try:
        if args.command == "commands":
            out: Any = commands(args.part, args.task, [s for s in args.suites.split(",") if s], args.runs, args.seed,
                                args.num_timesteps)
            if not emit_json(args.json, out):
                for c in out:
                    print(f"# {c['name']}: {c['what']}\n{c['train']}\n{c['export']}")
                    print("\n".join(c["evaluate"].values()) + "\n")
            return 0
        if args.command == "table":
            names = [n for n, _ in args.records]
            if len(set(names)) != len(names):
                raise ValueError(f"each configuration name once, got {names}")
            table = ablation_table(load_configuration_records(dict(args.records)), args.full, args.part,
                                   args.alpha, args.alternative, args.unit)
            text = markdown(table)
            if args.markdown:
                with open(args.markdown, "w") as f:
                    f.write(text)
            if not emit_json(args.json, table):
                print(text, end="")
            return 0
        out = exemplar_histograms(args.task, args.policy, args.slices, args.split, args.seed, args.png,
                                  None if args.env is None else dict(args.env), console, not args.no_progress)
        for r in out["slices"]:
            console.print(f"{r['name']}: improvement {1000 * r['improvement_mm']:+.1f} um; width error std "
                          f"{r['planner']['std_um']:.0f} -> {r['policy']['std_um']:.0f} um, skewness "
                          f"{r['planner']['skewness']:.2f} -> {r['policy']['skewness']:.2f}")
        emit_json(args.json, out)
        return 0
    except (ValueError, KeyError, OSError) as err:
        console.print(f"[red]studies.ablations: {err}[/red]")
        return 2


if __name__ == "__main__":
    sys.exit(main())
