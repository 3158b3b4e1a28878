"""The leaderboard: submission records ranked by score, per task and suite, as a markdown table
and a static HTML page (tables and figures inlined, opens offline).

An entry's score is the mean improvement of the average offset over the path planner (um, the
planner's prints under the same draws; `diwbench.benchmark.submission`), with its bootstrap 95%
interval; beside it the fraction of slices improved, the IQM, the one-sided p of the paired
t-test over slices and, for infill, the height std's change. Privileged entries (the flow
oracle reads the flow noise) are bounds, ranked with the rest but marked. A record that was
scored on slices whose built digests differ from the suite's frozen ones, or on part of a
suite, is left out with the reason.
"""

from __future__ import annotations

import base64
import html
import io
import math
from typing import Any, Sequence


def entry(record: dict[str, Any]) -> dict[str, Any]:
    """One leaderboard row of a submission record."""
    s = record["score"]
    pol = record["policy"]
    name = pol.get("name") or pol["spec"]
    if pol.get("policy") == "checkpoint":
        centre = {"path_planner": "on the planner", "flow_estimate": "on the flow-estimate law"}.get(
            pol.get("action_center"), "")
        name = f"PPO {centre}, trained on {pol.get('trained_on')}".replace(" ,", ",")
    row = {
        "name": name, "spec": pol["spec"], "policy": pol.get("policy"), "privileged": bool(pol.get("privileged")),
        "task": record["task"]["id"], "suite": record["suite"]["id"], "suite_name": record["suite"]["name"],
        "score": s["score"], "ci": s["score_ci95"], "iqm": s["iqm"],
        "fraction_slices_improved": s["fraction_slices_improved"], "n_slices": s["n_slices"], "n_draws": s["n_draws"],
        "p_one_sided": s["t_test_slices"]["p_one_sided"], "mean_offset_mm": s["mean_policy"],
        "planner_offset_mm": s["mean_reference"], "digest": pol.get("digest", "")[:12],
        "commit": (record.get("code") or {}).get("git_commit") or "", "device": (record.get("device") or {}).get("kind", ""),
        "date": record.get("date", ""), "command": record.get("command", ""),
    }
    if "height_std_um" in record:
        h = record["height_std_um"]
        row["height_std_um"] = {"planner": h["mean_reference"], "policy": h["mean_policy"]}
    dep = record.get("deposition")
    if dep:
        row["deposition_std_um"] = {"planner": dep["reference"]["std_um"], "policy": dep["policy"]["std_um"]}
    return row


def rank(records: Sequence[dict[str, Any]]) -> tuple[dict[tuple[str, str], list[dict[str, Any]]], list[str]]:
    """({(task, suite id): rows ranked by score, best first}, notes on the records left out).
    Of two records of one policy spec on one task and suite, the later date wins."""
    boards: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    notes = []
    for rec in records:
        suite = rec["suite"]
        label = f"{rec['policy']['spec']} on {rec['task']['id']} / {suite['id']}"
        if not suite.get("matches_manifest", False):
            notes.append(f"left out {label}: its slices were built to other digests than the suite's frozen ones")
            continue
        if not suite.get("complete", False):
            notes.append(f"left out {label}: scored on {suite.get('n_slices')} slices, not the whole suite")
            continue
        row = entry(rec)
        board = boards.setdefault((row["task"], row["suite"]), {})
        old = board.get(row["spec"])
        if old is None or row["date"] >= old["date"]:
            board[row["spec"]] = row
    ranked = {k: sorted(v.values(), key=lambda r: -r["score"]) for k, v in sorted(boards.items())}
    return ranked, notes


def _um(x) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{1000 * x:+.1f}"


def _p(x) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.2g}"


COLUMNS = ("rank", "controller", "score (um)", "95% CI (um)", "slices improved", "IQM (um)", "p", "offset (mm)",
           "device", "commit", "date")


def _cells(i: int, r: dict[str, Any]) -> list[str]:
    lo, hi = r["ci"]
    name = r["name"] + (" (privileged bound)" if r["privileged"] else "")
    cells = {"rank": str(i + 1), "controller": name, "score (um)": _um(r["score"]), "95% CI (um)": f"{_um(lo)} to {_um(hi)}",
             "slices improved": f"{round(r['fraction_slices_improved'] * r['n_slices'])}/{r['n_slices']}",
             "IQM (um)": _um(r["iqm"]), "p": _p(r["p_one_sided"]), "offset (mm)": f"{r['mean_offset_mm']:.4f}",
             "device": r["device"], "commit": r["commit"][:7], "date": r["date"]}
    return [cells[c] for c in COLUMNS]


def _planner_cells(rows) -> list[str]:
    """The reference row: the path planner under the same draws (score 0 by definition)."""
    filled = {"controller": "path planner (reference)", "score (um)": "0",
              "offset (mm)": f"{rows[0]['planner_offset_mm']:.4f}"}
    return [filled.get(c, "") for c in COLUMNS]


def commands(rows) -> list[str]:
    """The distinct commands that reproduce a board's rows, in rank order (controllers scored in
    one batch share one command)."""
    return list(dict.fromkeys(r["command"] for r in rows if r["command"]))


def to_markdown(ranked: dict, notes: Sequence[str] = ()) -> str:
    """The leaderboard as markdown: one table per task and suite."""
    lines = []
    for (task, suite), rows in ranked.items():
        planner = rows[0]["planner_offset_mm"] if rows else float("nan")
        lines += [f"### {task} on {suite}", "",
                  f"Planner's mean offset {planner:.4f} mm, {rows[0]['n_slices']} slices x {rows[0]['n_draws']} draws. "
                  "Score: the mean improvement over the planner (um; higher is better).", "",
                  "| " + " | ".join(COLUMNS) + " |", "|" + " --- |" * len(COLUMNS)]
        lines += ["| " + " | ".join(_cells(i, r)) + " |" for i, r in enumerate(rows)]
        lines += ["| " + " | ".join(_planner_cells(rows)) + " |"]
        lines += ["", "Reproduce: " + "; ".join(f"`{c}`" for c in commands(rows)), ""]
    if notes:
        lines += ["Left out:", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)


def _figure(rows, title: str) -> str:
    from diwbench.benchmark.plots import plot_scores

    buf = io.BytesIO()
    plot_scores(rows, buf, title)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def to_html(ranked: dict, notes: Sequence[str] = (), title: str = "diwbench leaderboard") -> str:
    """A self-contained HTML page: per task and suite, a figure of the scores and the table."""
    esc = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{esc(title)}</title><style>"
             "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
             "table{border-collapse:collapse;font-size:13px;margin:0.5em 0 1.5em}th,td{border-bottom:1px solid #ddd;"
             "padding:4px 8px;text-align:left}th{background:#f4f4f4}code{font-size:12px}img{max-width:100%}"
             "</style></head><body>", f"<h1>{esc(title)}</h1>",
             "<p>Closed-loop control of direct ink writing: each controller against the path planner on frozen "
             "held-out suites, under the same flow-noise draws. Score: mean improvement of the paper's average "
             "offset over the planner, in um (higher is better), with a bootstrap 95% interval over slices.</p>"]
    for (task, suite), rows in ranked.items():
        parts.append(f"<h2>{esc(task)} on {esc(suite)}</h2>")
        parts.append(f"<img alt='scores' src='{_figure(rows, f'{task} on {suite}')}'>")
        parts.append("<table><tr>" + "".join(f"<th>{esc(c)}</th>" for c in COLUMNS) + "</tr>")
        for i, r in enumerate(rows):
            parts.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in _cells(i, r)) + "</tr>")
        parts.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in _planner_cells(rows)) + "</tr>")
        parts.append("</table><p>Reproduce:</p><ul>" + "".join(
            f"<li><code>{esc(c)}</code></li>" for c in commands(rows)) + "</ul>")
    if notes:
        parts.append("<h2>Left out</h2><ul>" + "".join(f"<li>{esc(n)}</li>" for n in notes) + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts)
