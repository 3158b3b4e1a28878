"""The mismatch tool's outputs: a markdown report with figures, and the task with the fitted
physics as a task spec (TOML), so that the next policy trains on it.

    write_report(result, "out/mismatch")          # report.md, located.png, models.png, views.png
    write_task(result, "out/fitted.toml")          # [Outline-Tiny-v0-fitted] base = ..., effects = {...}
    base, overrides = read_task("out/fitted.toml")  # diwbench.make(base, **overrides)
"""

from __future__ import annotations

import datetime
import math
import os
import tomllib
from typing import Any

from diwbench.mismatch.library import KINDS, LIBRARY


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "-"
    return "-" if v is None else str(v)


def _params(params: dict[str, float], ci: dict[str, float] | None = None) -> str:
    ci = ci or {}
    return ", ".join(f"{k} {_fmt(v)}" + (f" ± {_fmt(ci[k])}" if k in ci else "") for k, v in params.items())


def verdict_text(result: dict[str, Any]) -> str:
    """The verdict in a sentence."""
    nom = result["nominal"]
    if result["verdict"] == "none":
        return (f"nothing to explain: the nominal replay's residual ({nom['residual']:.3g}) is at the floor that the "
                f"replays' own chance sets ({nom['floor']:.3g}, threshold {nom['floor_threshold']:.3g})")
    if result["verdict"] == "named":
        m = result["model"]
        kinds = {LIBRARY[n].kind for n in m["names"]}
        note = " (a measurement effect: the camera, not ink physics)" if kinds == {"measurement"} else ""
        if m.get("relative_to_reference"):
            note += " (the change from the reference prints)"
        return (f"{m['label']}{note}: {_params(m['params'], m['ci'])}; held-out residual {nom['residual']:.3g} -> "
                f"{m['heldout']:.3g} (floor threshold {_fmt(m.get('floor_threshold'))})")
    u = result["unexplained"]
    where = ", ".join(f"({r['x_mm']:.2f}, {r['y_mm']:.2f}) mm" for r in u["where"][:3])
    return (f"unexplained: no model of the library brings the held-out residual to its floor (best: "
            f"{u['best_candidate']}, {u['residual']:.3g} against a threshold of {u['floor_threshold']:.3g}); what "
            f"remains is largest at {where}")


def report_markdown(result: dict[str, Any], figures: dict[str, str]) -> str:
    """The report as markdown; figures {name: file name} are linked where they fit."""
    nom, loc = result["nominal"], result["located"]
    lines = [f"# Mismatch report: {', '.join(os.path.basename(p) for p in result['recordings'])}", "",
             f"Task {result['task']}, slices {result['slices']}, {sum(result['steps'])} steps; "
             f"{result['replays']} replays in {result['wall_s']:.0f} s.", "",
             f"**Verdict**: {verdict_text(result)}.", ""]
    ref = result.get("reference")
    if ref:
        lines += [f"**Reference**: {len(ref['recordings'])} prints believed nominal "
                  f"({', '.join(os.path.basename(p) for p in ref['recordings'])}); the simulator calibrated to them with "
                  f"{ref['model'] or 'no effect'} {_params(ref['effects']) if ref['effects'] else ''} (held-out residual "
                  f"{ref['residual']:.3g} -> {ref['left']:.3g}); floor factor {ref['floor_factor']:.3g} "
                  f"({ref['margin']:g} x what the references leave). Every replay starts from that calibration; "
                  "fitted values are the print's change from it.", ""]
    lines += ["## Where", ""]
    for rec in loc["recordings"]:
        clock = rec["clock"]
        lines += [f"- `{os.path.basename(rec['path'])}` (slice {rec['slice']}): the recording holds "
                  f"{rec['recording_holds']} than the nominal replay; {rec['steps_over_tolerance']} of {rec['steps']} "
                  f"steps over the replay tolerance (first: {rec['first_step_over']}), worst printing step "
                  f"{rec['worst_step']}; clock: log {clock['log_duration_s']:.2f} s, replay "
                  f"{clock['replay_duration_s']:.2f} s (steps differ by up to {clock['max_step_time_difference_s']:.3f} s)."]
    if "located" in figures:
        lines += ["", f"![located]({figures['located']})"]
    lines += ["", "Bed regions of largest residual (over every view that saw them):", "",
              "| x (mm) | y (mm) | residual | views |", "| --- | --- | --- | --- |"]
    lines += [f"| {r['x_mm']:.2f} | {r['y_mm']:.2f} | {r['residual']:+.3g} | {r['views']} |" for r in loc["where"]]
    lines += ["", "Signature (residual, recorded minus replayed, by class; z: over its chance spread):", "",
              "| class | meaning | mean | z |", "| --- | --- | --- | --- |"]
    lines += [f"| {s['class']} | {s['meaning']} | {_fmt(s['mean_residual'])} | {_fmt(s['z'])} |" for s in loc["signature"]]
    corr = loc["recordings"][0]["correlation_with_material"]
    lines += ["", "Correlation of the per-step material difference with the path's features (first recording): "
              + ", ".join(f"{k} {_fmt(v)}" for k, v in corr.items()) + "."]
    lines += ["", "## Models", "",
              f"Nominal residual {nom['residual']:.3g}; the replays' chance: floor {nom['floor']:.3g}, spread "
              f"{nom['chance_sd']:.3g}; a model must beat the nominal by {result['settings']['z_chance']:g} spreads and "
              f"{100 * result['settings']['min_improvement']:.0f}%, and reach {result['settings']['floor_factor']:g} "
              f"times the floor (its own, where that is larger). Residuals are on held-out steps (windows of {result['settings']['window']} steps, "
              "each half fitted on the other).", "",
              "| model | kind | fitted (95%) | held-out | training | improvement | floor | signature | beats chance | reaches floor |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in result["candidates"]:
        lines.append(f"| {c['label']} | {', '.join(c['kind'])} | {_params(c['params'], c['ci'])} | {c['heldout']:.3g} | "
                     f"{c['train']:.3g} | {100 * c['improvement']:.0f}% | {_fmt(c.get('floor'))} | "
                     f"{c['signature_similarity']:+.2f} | {'yes' if c['beats_chance'] else 'no'} | "
                     f"{'yes' if c['reaches_floor'] else 'no'} |")
    if result.get("screened_out"):
        lines += ["", "Not fitted further (their first, linear step explains little next to the best one's): "
                  + ", ".join(f"{k} ({100 * v['linear_gain']:.1f}%)" for k, v in result["screened_out"].items()) + "."]
    if "models" in figures:
        lines += ["", f"![models]({figures['models']})"]
    if "views" in figures:
        lines += ["", f"![views]({figures['views']})"]
    lines += ["", "## The library", "", "| effect | kind | parameters | physics |", "| --- | --- | --- | --- |"]
    lines += [f"| {e.name} | {e.kind} ({KINDS[e.kind]}) | {', '.join(e.params)} | {e.physics} |"
              for e in LIBRARY.values() if e.name in result["effects_tried"]]
    if result["verdict"] == "unexplained":
        u = result["unexplained"]
        lines += ["", "## Unexplained", "", f"Best model {u['best_candidate']}: held-out residual {u['residual']:.3g} "
                  f"against a threshold of {u['floor_threshold']:.3g}. Worst printing steps left:", ""]
        lines += [f"- step {w['step']} (t = {w['t_end_s']:.2f} s): {w['residual']:.3g}" for w in u["worst_steps"]]
        lines += ["", "What remains, by class: " + ", ".join(
            f"{s['class']} z {_fmt(s['z'])}" for s in u["signature"] if s["z"] is not None and abs(s["z"]) > 3) + "."]
    return "\n".join(lines) + "\n"


def write_report(result: dict[str, Any], out_dir: str, title: str = "") -> str:
    """Write report.md and its figures into `out_dir`; returns the report's path."""
    from diwbench.mismatch import plots

    os.makedirs(out_dir, exist_ok=True)
    figures = {"located": "located.png", "models": "models.png", "views": "views.png"}
    plots.plot_located(result, os.path.join(out_dir, figures["located"]), title=title)
    if result["candidates"]:
        plots.plot_models(result, os.path.join(out_dir, figures["models"]), title=title)
    else:
        figures.pop("models")
    plots.plot_views(result, os.path.join(out_dir, figures["views"]))
    path = os.path.join(out_dir, "report.md")
    with open(path, "w") as f:
        f.write(report_markdown(result, figures))
    return path


# ---- the task with the fitted physics ---------------------------------------------------------
def _toml_value(v: Any) -> str:
    """A TOML value of the JSON-like kinds a task spec holds (Python reads TOML, it does not write
    it, and these inline values are all a spec needs)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"a task spec cannot hold {v!r}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"a task spec cannot hold a {type(v).__name__}: {v!r}")


def fitted_task(result: dict[str, Any], task_id: str | None = None) -> tuple[str, dict[str, Any]]:
    """(id, spec) of the recordings' task with the named model's effects (none for a verdict
    other than "named"): the task, its recorded overrides and `effects`."""
    base = str(result["task"])
    ctx = result.get("_ctx")
    overrides = dict(ctx["recs"][0].log.metadata.get("env_overrides") or {}) if ctx else {}
    effects = dict(overrides.pop("effects", {}) or {})
    ref = result.get("reference") or {}
    effects.update({k: round(float(v), 6) for k, v in (ref.get("effects") or {}).items()})  # the printer's own
    if result["verdict"] == "named":
        m = result["model"]  # a summary without task_effects (written before it existed) holds them as params
        effects.update({k: round(float(v), 6) for k, v in (m.get("task_effects") or m["params"]).items()})
    spec = {"description": f"{base} with the physics `diwbench mismatch` fitted"
                          + (f" ({result['model']['label']})" if result["verdict"] == "named" else " (none named)"),
            "base": base, **overrides, "effects": effects}
    return task_id or f"{base}-fitted", spec


def write_task(result: dict[str, Any], path: str, task_id: str | None = None) -> dict[str, Any]:
    """Write the fitted task (`fitted_task`) as a TOML task spec to `path`; returns the spec."""
    tid, spec = fitted_task(result, task_id)
    lines = [f"# Written by `diwbench mismatch` on {datetime.date.today().isoformat()} from "
             f"{', '.join(os.path.basename(p) for p in result['recordings'])}: {verdict_text(result)}.",
             "# Use it with any command as --env overrides (diwbench.mismatch.report.read_task gives them), "
             "or copy the table into a task file.", f'["{tid}"]' if not tid.replace("-", "").replace("_", "").isalnum()
             else f"[{tid}]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in spec.items()]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return spec


def read_task(path: str) -> tuple[str, dict[str, Any]]:
    """(base task id, overrides) of a task file written by `write_task`, for
    `diwbench.make(base, **overrides)`; ValueError naming the file if it is not one."""
    try:
        with open(path, "rb") as f:
            tables = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{path}: not a readable task file ({err})") from None
    if len(tables) != 1:
        raise ValueError(f"{path}: a task file holds one task table, this one {len(tables)}")
    (tid, spec), = tables.items()
    if not isinstance(spec, dict) or "base" not in spec:
        raise ValueError(f"{path}: task [{tid}] has no base task")
    return spec["base"], {k: v for k, v in spec.items() if k not in ("base", "description")}

