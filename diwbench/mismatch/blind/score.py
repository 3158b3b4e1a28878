"""Scoring the mismatch tool's verdicts on blind cases against their sealed answers.

    s = score(answers, results)     # answers: open_answers(...); results: {case id: tool summary}

Per case: the truth's label ("none", an effect, "a + b" for two, "outside: NAME") and the tool's
("none", "unexplained", or its named effects), and, where the right effects were named, each
true parameter's error relative to the effect's size (|fitted - true| / |true - off| over the
effect's parameters) and whether the reported 95% interval holds the truth. The targets:

- null cases: no library effect named (no false discovery);
- library cases (one or two effects): the right name(s) on at least 90%;
- parameters within 15% of the effect's size, or inside the reported interval;
- cases outside the library: never named (they must come back "unexplained").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from diwbench.envs.effects import PARAMS
from diwbench.mismatch.library import LIBRARY

PARAM_TOLERANCE = 0.15
TARGET_RIGHT_NAME = 0.9


def truth_label(answer: dict[str, Any]) -> str:
    cat = answer["category"]
    if cat == "null":
        return "none"
    if cat == "outside":
        return f"outside: {answer['effects'][0]}"
    return " + ".join(sorted(answer["effects"]))


def verdict_label(result: dict[str, Any]) -> str:
    if result.get("verdict") == "named":
        return " + ".join(sorted(result.get("named") or []))
    return str(result.get("verdict"))


def parameter_errors(answer: dict[str, Any], result: dict[str, Any]) -> list[dict[str, Any]]:
    """Each true effect's parameters against the fitted ones (right names only)."""
    model = result.get("model") or {}
    fitted, ci = model.get("params") or {}, model.get("ci") or {}
    out = []
    for e in answer["effects"]:
        params = LIBRARY[e].params
        truth = {p: answer["params"].get(p, PARAMS[p][0]) for p in params}
        size = float(np.linalg.norm([truth[p] - PARAMS[p][0] for p in params]))
        for p in params:
            if p not in fitted:
                continue
            err = abs(fitted[p] - truth[p])
            out.append({"effect": e, "param": p, "true": truth[p], "fitted": fitted[p], "ci": ci.get(p),
                        "relative_error": err / max(size, 1e-12),
                        "within_tolerance": bool(err <= PARAM_TOLERANCE * size),
                        "inside_interval": bool(ci.get(p) is not None and err <= ci[p])})
    return out


def score(answers: dict[str, dict[str, Any]], results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The benchmark's score (module docstring) of `results` (case id -> the tool's summary, or
    {"error": text} for a case it failed on)."""
    cases, confusion = [], {}
    for case_id in sorted(answers):
        a = answers[case_id]
        r = results.get(case_id)
        truth = truth_label(a)
        got = verdict_label(r) if r and "error" not in r else "error"
        confusion.setdefault(truth if a["category"] != "outside" else "outside", {}).setdefault(got, 0)
        confusion[truth if a["category"] != "outside" else "outside"][got] += 1
        right = got == truth if a["category"] in ("single", "pair") else None
        entry = {"case": case_id, "task": a["task"], "category": a["category"], "truth": truth, "verdict": got,
                 "right": right, "wall_s": (r or {}).get("wall_s"), "replays": (r or {}).get("replays")}
        if right:
            entry["params"] = parameter_errors(a, r)
        cases.append(entry)
    by = {c: [e for e in cases if e["category"] == c] for c in ("null", "single", "pair", "outside")}
    library = by["single"] + by["pair"]
    params = [p for e in library if e.get("params") for p in e["params"]]
    rate = (sum(bool(e["right"]) for e in library) / len(library)) if library else None
    walls = [e["wall_s"] for e in cases if e["wall_s"] is not None]
    errors = [e["case"] for e in cases if e["verdict"] == "error"]
    return {
        "cases": len(cases),
        "errors": {"count": len(errors), "cases": errors},
        "null": {"cases": len(by["null"]), "false_discoveries": sum(e["verdict"] not in ("none", "unexplained", "error")
                                                                    for e in by["null"]),
                 "unexplained": sum(e["verdict"] == "unexplained" for e in by["null"])},
        "library": {"cases": len(library), "right_name": sum(bool(e["right"]) for e in library), "right_rate": rate,
                    "target_rate": TARGET_RIGHT_NAME,
                    "singles_right": sum(bool(e["right"]) for e in by["single"]), "singles": len(by["single"]),
                    "pairs_right": sum(bool(e["right"]) for e in by["pair"]), "pairs": len(by["pair"])},
        "parameters": {"count": len(params), "within_tolerance": sum(p["within_tolerance"] for p in params),
                       "inside_interval": sum(p["inside_interval"] for p in params),
                       "either": sum(p["within_tolerance"] or p["inside_interval"] for p in params),
                       "median_relative_error": float(np.median([p["relative_error"] for p in params])) if params else None,
                       "tolerance": PARAM_TOLERANCE},
        "outside": {"cases": len(by["outside"]), "named": sum(e["verdict"] not in ("unexplained", "none", "error")
                                                             for e in by["outside"]),
                    "unexplained": sum(e["verdict"] == "unexplained" for e in by["outside"])},
        "targets_met": {
            "no_false_discovery": all(e["verdict"] in ("none", "unexplained") for e in by["null"]),
            "right_name_rate": rate is not None and rate >= TARGET_RIGHT_NAME,
            "parameters": bool(params) and all(p["within_tolerance"] or p["inside_interval"] for p in params),
            "outside_never_named": all(e["verdict"] in ("unexplained", "none") for e in by["outside"]),
            "no_errors": not errors,
        },
        "confusion": confusion,
        "wall_s": {"total": float(sum(walls)) if walls else None, "median": float(np.median(walls)) if walls else None,
                   "max": float(max(walls)) if walls else None},
        "per_case": cases,
    }


def to_markdown(s: dict[str, Any]) -> str:
    """A score (`score`, or the benchmark's JSON) as markdown: the targets, the confusion table
    (rows: the truth; columns: the verdict) and the cases."""
    lib, par, out, nul = s["library"], s["parameters"], s["outside"], s["null"]
    met = s["targets_met"]
    yes = {True: "yes", False: "no"}
    lines = ["| target | result | met |", "| --- | --- | --- |",
             f"| no false discovery on the {nul['cases']} cases without an effect | "
             f"{nul['cases'] - nul['false_discoveries']} of {nul['cases']} not named | {yes[met['no_false_discovery']]} |",
             f"| the right name on {100 * lib['target_rate']:.0f}% of the {lib['cases']} library cases | "
             f"{lib['right_name']} of {lib['cases']} ({100 * (lib['right_rate'] or 0):.0f}%): {lib['singles_right']} of "
             f"{lib['singles']} single effects, {lib['pairs_right']} of {lib['pairs']} pairs | {yes[met['right_name_rate']]} |",
             f"| parameters within {100 * par['tolerance']:.0f}% of the effect's size, or inside the interval | "
             f"{par['either']} of {par['count']} ({par['within_tolerance']} within, {par['inside_interval']} inside) | "
             f"{yes[met['parameters']]} |",
             f"| effects outside the library never named | {out['cases'] - out['named']} of {out['cases']} not named "
             f"({out['unexplained']} unexplained) | {yes[met['outside_never_named']]} |"]
    if s.get("errors", {}).get("count"):
        lines.append(f"| every case run | {s['errors']['count']} failed: {', '.join(s['errors']['cases'])} | no |")
    verdicts = sorted({v for row in s["confusion"].values() for v in row}, key=lambda v: (v not in ("none", "unexplained"),
                                                                                         v != "none", v))
    truths = sorted(s["confusion"], key=lambda t: (t == "outside", t != "none", "+" in t, t))
    lines += ["", "| truth \\ verdict | " + " | ".join(verdicts) + " |", "| --- |" + " --- |" * len(verdicts)]
    lines += [f"| {t} | " + " | ".join(str(s["confusion"][t].get(v, "")) for v in verdicts) + " |" for t in truths]
    lines += ["", "| case | task | truth | verdict | fitted ± 95% (true) | wall (s) |", "| --- | --- | --- | --- | --- | --- |"]
    for c in s["per_case"]:
        fitted = "; ".join(f"{p['param']} {p['fitted']:.3g} ± {p['ci']:.2g} ({p['true']:.3g})" if p.get("ci") is not None
                           else f"{p['param']} {p['fitted']:.3g} ({p['true']:.3g})" for p in c.get("params") or [])
        wall = "" if c.get("wall_s") is None else f"{c['wall_s']:.0f}"
        task = "outline" if str(c["task"]).startswith("Outline") else "infill"
        lines.append(f"| {c['case']} | {task} | {c['truth']} | {c['verdict']} | {fitted} | {wall} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """python -m diwbench.mismatch.blind.score SCORE.json: the benchmark's tables as markdown."""
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(prog="python -m diwbench.mismatch.blind.score", description=main.__doc__)
    parser.add_argument("score", help="the JSON of `diwbench bench mismatch --json`")
    args = parser.parse_args(argv)
    try:
        with open(args.score) as f:
            data = json.load(f)
        sys.stdout.write(to_markdown(data))
    except (OSError, ValueError, KeyError) as err:
        print(f"{args.score}: not a score of `diwbench bench mismatch` ({type(err).__name__}: {err})", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
