"""`diwbench bench mismatch`: the mismatch tool tested blind on recordings of an independent
printer model (`diwbench.mismatch.blind`): the confusion table, parameter errors and wall times.

    diwbench bench mismatch --out out/blind --json out/blind/score.json          # 41 cases
    diwbench bench mismatch --cases quick --out out/blind-quick                  # 3 cases

Three steps, each kept on disk so that a run cut short goes on where it stopped (--resume):
the cases are drawn from --seed and printed into OUT/logs, their answers written apart to
OUT/sealed/answers.json and sealed by hashes beside the logs, and --references nominal prints
per task into OUT/reference (calibrated once per task: OUT/reference/TASK.json); the tool runs
on each log of OUT/logs (it is given nothing else but its task's reference prints) and its
summary goes to OUT/results/CASE.json; then, and only then, the scorer opens the answers,
checks them against their seals, and scores.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

from diwbench.bench.common import device_info

SEED = 2026
"""The benchmark's seed (the blind printer's calibration used other prints: BeadLaw)."""
REFERENCES = 3
"""Reference prints per task: nominal prints of the same printer and ink (other slices and
speeds), the prints a user makes the same day and gives the tool as `--reference`."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cases", choices=("full", "quick"), default="full",
                        help="full: 41 recordings, outline and infill (default); quick: 3")
    parser.add_argument("--seed", type=int, default=SEED, help=f"seed of the cases (default {SEED})")
    parser.add_argument("--out", default="out/bench_mismatch", help="folder for logs/, sealed/ and results/")
    parser.add_argument("--resume", action="store_true",
                        help="keep the logs and results already in --out (drawn from the same --seed and --cases)")
    parser.add_argument("--only", default=None, metavar="CASE,CASE", help="run the tool on these cases only")
    parser.add_argument("--batch", type=int, default=None, help="replays per compiled call (the tool's --batch)")
    parser.add_argument("--floor-factor", type=float, default=None,
                        help="the tool's --floor-factor (default: by the logs' source, a printer's)")
    parser.add_argument("--pairs", type=int, default=None, help="the tool's --pairs (default: the tool's)")
    parser.add_argument("--references", type=int, default=REFERENCES, metavar="N",
                        help="print N nominal reference prints per task (other slices and speeds) and give them to the "
                             f"tool as the printer's reference (its --reference; default {REFERENCES}); 0: none, the "
                             "tool against the bare simulator")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from diwbench.mismatch import explain_mismatch, summary
    from diwbench.mismatch.blind.cases import SEALS_FILE, draw_cases, open_answers, write_cases
    from diwbench.mismatch.blind.score import score
    from diwbench.recording import read_print_log

    t0 = time.perf_counter()
    logs_dir = os.path.join(args.out, "logs")
    answers_path = os.path.join(args.out, "sealed", "answers.json")
    results_dir = os.path.join(args.out, "results")
    stamp_path = os.path.join(args.out, "cases.json")
    tool_options = {k: v for k, v in (("floor_factor", args.floor_factor), ("pairs", args.pairs)) if v is not None}
    if args.references < 0:
        raise ValueError(f"--references must be >= 0, got {args.references}")
    stamp = {"seed": args.seed, "cases": args.cases, **tool_options}
    if args.references:
        stamp["references"] = args.references
    cases = draw_cases(args.seed, args.cases)
    console = Console(stderr=True)
    fresh = not (args.resume and os.path.isfile(os.path.join(logs_dir, SEALS_FILE)) and os.path.isfile(stamp_path))
    if not fresh:
        with open(stamp_path) as f:
            if json.load(f) != stamp:
                raise ValueError(f"{args.out} holds cases of another --seed, --cases or tool options ({stamp_path}); "
                                 "run without --resume or elsewhere")
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, disable=args.no_progress) as bar:
        t_gen = time.perf_counter()
        if fresh:
            task = bar.add_task("printing the cases", total=len(cases))
            write_cases(cases, logs_dir, answers_path, on_case=lambda i, n: bar.update(task, completed=i))
            os.makedirs(args.out, exist_ok=True)
            with open(stamp_path, "w") as f:
                json.dump(stamp, f)
        t_gen = time.perf_counter() - t_gen
        references = _references(args, bar, fresh) if args.references else {}
        os.makedirs(results_dir, exist_ok=True)
        only = None if args.only is None else set(args.only.split(","))
        todo = [c.case_id for c in cases if only is None or c.case_id in only]
        task = bar.add_task("running the tool", total=len(todo))
        for i, case_id in enumerate(todo):
            out_path = os.path.join(results_dir, f"{case_id}.json")
            if args.resume and os.path.isfile(out_path):
                bar.update(task, completed=i + 1)
                continue
            try:
                log = read_print_log(os.path.join(logs_dir, f"{case_id}.mcap"))
                res = summary(explain_mismatch([log], batch=args.batch, reference=references.get(log.metadata["task"]),
                                               **tool_options))
            except Exception as err:  # a case the tool fails on is scored as such, the run goes on
                res = {"error": f"{type(err).__name__}: {err}"}
            from diwbench.jsonio import write_json

            write_json(out_path, res)
            bar.update(task, completed=i + 1)
    results = {}
    for c in cases:
        p = os.path.join(results_dir, f"{c.case_id}.json")
        if os.path.isfile(p):
            with open(p) as f:
                results[c.case_id] = json.load(f)
    answers = open_answers(answers_path, logs_dir)  # only now, after every run
    if only is not None:
        answers = {k: v for k, v in answers.items() if k in only}
    out = {"benchmark": "mismatch", **device_info(), "seed": args.seed, "cases_kind": args.cases, "out": args.out,
           "tool_options": tool_options, "references": {t: {k: v for k, v in r.items() if k != "recordings"}
                                                        for t, r in references.items()}, "generation_s": round(t_gen, 2), **score(answers, results)}
    out["bench_wall_s"] = round(time.perf_counter() - t0, 2)
    return out


def _references(args, bar, fresh: bool) -> dict[str, dict[str, Any]]:
    """{task: the printer's reference (`diwbench.mismatch.reference.calibrate`)}: the reference
    prints printed (unless resumed) into OUT/reference and calibrated once per task, kept in
    OUT/reference/TASK.json."""
    from diwbench.jsonio import write_json
    from diwbench.mismatch.blind.cases import draw_references, write_references
    from diwbench.mismatch.reference import calibrate
    from diwbench.recording import read_print_log

    folder = os.path.join(args.out, "reference")
    refs = draw_references(args.seed, args.references)
    paths: dict[str, list[str]] = {}
    for c in refs:
        paths.setdefault(c.task, []).append(os.path.join(folder, f"{c.case_id}.mcap"))
    if fresh or not all(os.path.isfile(p) for ps in paths.values() for p in ps):
        task = bar.add_task("printing the reference prints", total=None)
        write_references(refs, folder)
        bar.update(task, completed=1, total=1)
    out = {}
    for t, ps in paths.items():
        cached = os.path.join(folder, f"{t}.json")
        if not fresh and os.path.isfile(cached):
            with open(cached) as f:
                out[t] = json.load(f)
            continue
        task = bar.add_task(f"calibrating to the {t} references", total=None)
        out[t] = calibrate([read_print_log(p) for p in ps], batch=args.batch)
        write_json(cached, out[t])
        bar.update(task, completed=1, total=1)
    return out
