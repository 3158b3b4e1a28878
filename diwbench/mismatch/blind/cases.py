"""Blind test cases for the mismatch tool: drawn from a seed, printed by the independent printer
model (`diwbench.mismatch.blind.printer`), their answers sealed.

    cases = draw_cases(seed=2026)                          # the full benchmark: 41 recordings
    write_cases(cases, "out/blind/logs", "out/blind/sealed/answers.json")

`write_cases` writes each case's log (named by its case id alone) to the logs folder, the
answers to a file of their own (keep it apart: the tool is run on the logs folder only), and
beside the logs SEALS_FILE, a SHA-256 of each answer with a salt drawn for it: the scorer
(`diwbench.mismatch.blind.score`) opens the answers only after the tool's runs and refuses an
answer whose hash does not match its seal.

A case is a print of an outline or infill slice of the tiny tasks (Outline-Tiny-v0,
Infill-Tiny-v0) at speeds that change every few steps, under no effect, one effect of the
library at a plausible size, two at once, or an effect outside the library (printer.OUTSIDE).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import secrets
from typing import Any

import numpy as np

from diwbench.mismatch.blind.printer import BlindPrinter, Truth

TASKS = {"outline": "Outline-Tiny-v0", "infill": "Infill-Tiny-v0"}
SEALS_FILE = "SEALS.json"
SLICES = 4

SINGLE = ("flow_gain", "pressure_lag", "ooze", "flow_drift", "spreading", "evaporation", "bed_height", "bed_tilt",
          "backlash", "camera_offset", "camera_gain")
PAIRS = (("flow_gain", "pressure_lag", "infill"), ("camera_gain", "flow_gain", "outline"),
         ("bed_tilt", "evaporation", "infill"), ("camera_offset", "flow_drift", "outline"),
         ("pressure_lag", "ooze", "infill"), ("backlash", "flow_gain", "infill"))
OUTSIDE = ("clog", "wobble", "vignetting", "bed_bump")
NOT_ON = {"ooze": ("outline",)}
"""Effects a task's prints cannot show: an outline of the tiny tasks is one run, whose only stop
is its last step, under the nozzle's mask of the last view."""


def composition(kind: str = "full") -> list[tuple[str, tuple[str, ...], str]]:
    """The cases of a benchmark as (category, effects, task): "full" (41: 6 without an effect,
    every library effect on both tasks where it shows, 6 pairs, 4 effects outside the library
    on both), "quick" (3: a null outline, a flow gain on infill, vignetting on an outline)."""
    if kind == "quick":
        return [("null", (), "outline"), ("single", ("flow_gain",), "infill"), ("outside", ("vignetting",), "outline")]
    if kind != "full":
        raise ValueError(f"composition must be 'full' or 'quick', got {kind!r}")
    out = [("null", (), t) for t in ("outline", "infill") for _ in range(3)]
    out += [("single", (e,), t) for e in SINGLE for t in ("outline", "infill") if t not in NOT_ON.get(e, ())]
    out += [("pair", (a, b), t) for a, b, t in PAIRS]
    out += [("outside", (e,), t) for e in OUTSIDE for t in ("outline", "infill")]
    return out


def _sign(rng) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def draw_effect(name: str, rng, task: str) -> dict[str, float]:
    """A plausible size of library effect `name` (parameters of diwbench.envs.effects)."""
    u = rng.uniform
    if name == "flow_gain":
        return {"flow_gain": 1.0 + _sign(rng) * u(0.15, 0.35)}
    if name == "pressure_lag":
        return {"pressure_lag_s": u(0.5, 1.5)}
    if name == "ooze":
        return {"ooze_mm3": u(0.03, 0.08)}
    if name == "flow_drift":
        return {"flow_drift_per_s": _sign(rng) * u(0.015, 0.03) * (0.6 if task == "infill" else 1.0)}
    if name == "spreading":
        return {"spreading_factor": u(8.0, 20.0)}
    if name == "evaporation":
        return {"evaporation_per_s": u(0.02, 0.05)}
    if name == "bed_height":
        return {"bed_height_mm": _sign(rng) * u(0.04, 0.07)}
    if name == "bed_tilt":  # 0.08 to 0.12 mm across the 2.5 mm prints of the tiny tasks
        mag, ang = u(0.03, 0.05), rng.choice([0.0, 0.5, 1.0, 1.5]) * np.pi + u(-0.2, 0.2)
        return {"bed_tilt_x": float(mag * np.cos(ang)), "bed_tilt_y": float(mag * np.sin(ang))}
    if name == "backlash":
        return {"backlash_mm": u(0.06, 0.12)}
    if name == "camera_offset":
        mag, ang = u(0.1, 0.25), u(0, 2 * np.pi)
        return {"camera_offset_x_mm": float(mag * np.cos(ang)), "camera_offset_y_mm": float(mag * np.sin(ang))}
    if name == "camera_gain":
        return {"camera_gain": 1.0 + _sign(rng) * u(0.15, 0.3), "camera_bias": u(-0.04, 0.04)}
    raise ValueError(f"no effect {name!r} in the library")


def draw_outside(name: str, rng, steps: int, bed_mm: float) -> dict[str, float]:
    """A size of effect `name` of printer.OUTSIDE."""
    u = rng.uniform
    if name == "clog":
        return {"clog_step": float(rng.integers(4, max(5, steps - 10))), "clog_factor": u(0.1, 0.35)}
    if name == "wobble":
        return {"wobble_mm": u(0.05, 0.09), "wobble_period_mm": u(0.9, 1.6)}
    if name == "vignetting":
        return {"vignetting": u(0.3, 0.5)}
    if name == "bed_bump":
        c = 0.5 * bed_mm
        return {"bump_mm": u(0.06, 0.1), "bump_sigma_mm": u(0.3, 0.5), "bump_x": c + _sign(rng) * 1.25 + u(-0.3, 0.3),
                "bump_y": c + u(-0.8, 0.8)}
    raise ValueError(f"no effect {name!r} outside the library")


@dataclasses.dataclass
class Case:
    """One blind case: its id, task, slice, actions (T, 2), the printer's seed, and the answer
    (category, effects, the Truth) that the tool must not see."""

    case_id: str
    task: str
    slice_index: int
    actions: np.ndarray
    seed: int
    category: str
    effects: tuple[str, ...]
    truth: Truth

    def answer(self) -> dict[str, Any]:
        return {"case": self.case_id, "task": self.task, "slice": self.slice_index, "category": self.category,
                "effects": list(self.effects), "params": dict(self.truth.effects), "outside": dict(self.truth.outside)}


def _speeds(rng, steps: int) -> np.ndarray:
    """Actions (steps, 2): speeds of 0.9 to 1.5 mm/s, each held for 4 to 8 steps; offset 0."""
    out = np.zeros((steps, 2), np.float32)
    t = 0
    while t < steps:
        n = int(rng.integers(4, 9))
        v = rng.uniform(0.9, 1.5)
        out[t:t + n, 0] = 2.0 * (v - 0.2) / 1.8 - 1.0
        t += n
    return out


def draw_cases(seed: int = 2026, kind: str = "full") -> list[Case]:
    """The cases of `composition(kind)`, drawn from `seed` and shuffled (their ids say nothing)."""
    rng = np.random.default_rng(seed)
    comp = composition(kind)
    order = rng.permutation(len(comp))
    cases = []
    for k, i in enumerate(order):
        category, effects, t = comp[i]
        task = TASKS[t]
        steps = 60 if t == "outline" else 120
        truth = Truth()
        if category in ("single", "pair"):
            for e in effects:
                truth.effects.update(draw_effect(e, rng, t))
        elif category == "outside":
            truth.outside.update(draw_outside(effects[0], rng, 25 if t == "outline" else 32, 6.0))
        cases.append(Case(case_id=f"case-{k:02d}", task=task, slice_index=int(rng.integers(0, SLICES)),
                          actions=_speeds(rng, steps), seed=int(rng.integers(0, 2 ** 31 - 1)), category=category,
                          effects=tuple(effects), truth=truth))
    return sorted(cases, key=lambda c: c.case_id)


def draw_references(seed: int = 2026, per_task: int = 3, tasks=("outline", "infill")) -> list[Case]:
    """Reference prints: `per_task` prints of each task without any effect (other slices' and
    speeds' draws, from a stream of their own), the prints a user makes the same day with the same
    printer and ink and believes nominal (`diwbench.mismatch.reference`). Not blind: they are
    nominal by construction, and the tool is told so."""
    if per_task < 0:
        raise ValueError(f"per_task must be >= 0, got {per_task}")
    rng = np.random.default_rng([seed, 0x5EF])
    out = []
    for t in tasks:
        steps = 60 if t == "outline" else 120
        for k in range(per_task):
            out.append(Case(case_id=f"reference-{t}-{k}", task=TASKS[t], slice_index=int(rng.integers(0, SLICES)),
                            actions=_speeds(rng, steps), seed=int(rng.integers(0, 2 ** 31 - 1)), category="reference",
                            effects=(), truth=Truth()))
    return out


def _print_case(printers: dict[str, BlindPrinter], case: Case, folder: str) -> str:
    """Print `case` into folder/CASE_ID.mcap (replacing an earlier run's: the benchmark's own
    outputs are printed anew), with one printer per task made once (`printers` keeps them);
    returns the path."""
    if case.task not in printers:
        printers[case.task] = BlindPrinter(case.task)
    path = os.path.join(folder, f"{case.case_id}.mcap")
    printers[case.task].write(path, slice_index=case.slice_index, actions=case.actions, truth=case.truth,
                              seed=case.seed, overwrite=True, case=case.case_id)
    return path


def write_references(refs: list[Case], folder: str | os.PathLike) -> dict[str, list[str]]:
    """Print the reference prints into `folder` (CASE_ID.mcap, replacing an earlier run's);
    returns {task: [paths]}."""
    folder = os.fspath(folder)
    os.makedirs(folder, exist_ok=True)
    printers: dict[str, BlindPrinter] = {}
    out: dict[str, list[str]] = {}
    for case in refs:
        out.setdefault(case.task, []).append(_print_case(printers, case, folder))
    return out


def _digest(answer: dict[str, Any], salt: str) -> str:
    return hashlib.sha256((salt + json.dumps(answer, sort_keys=True)).encode()).hexdigest()


def write_cases(cases: list[Case], logs_dir: str | os.PathLike, answers_path: str | os.PathLike,
                on_case=None) -> list[str]:
    """Print every case into `logs_dir` (CASE_ID.mcap, replacing an earlier run's), write the
    answers to `answers_path` and the seals to logs_dir/SEALS_FILE; returns the log paths.
    on_case(i, n) after each."""
    logs_dir, answers_path = os.fspath(logs_dir), os.fspath(answers_path)
    if os.path.abspath(os.path.dirname(answers_path)) == os.path.abspath(logs_dir):
        raise ValueError(f"the answers ({answers_path}) must not lie in the logs folder {logs_dir}: the tool reads it")
    os.makedirs(logs_dir, exist_ok=True)
    os.makedirs(os.path.dirname(answers_path) or ".", exist_ok=True)
    printers: dict[str, BlindPrinter] = {}
    answers, seals, paths = {}, {}, []
    for i, case in enumerate(cases):
        path = _print_case(printers, case, logs_dir)
        salt = secrets.token_hex(16)
        answer = case.answer()
        answers[case.case_id] = {"salt": salt, "answer": answer}
        seals[case.case_id] = _digest(answer, salt)
        paths.append(path)
        if on_case is not None:
            on_case(i + 1, len(cases))
    with open(answers_path, "w") as f:
        json.dump(answers, f, indent=1, sort_keys=True)
    with open(os.path.join(logs_dir, SEALS_FILE), "w") as f:
        json.dump(seals, f, indent=1, sort_keys=True)
    return paths


def open_answers(answers_path: str | os.PathLike, logs_dir: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """The answers, each checked against its seal beside the logs (ValueError naming a case
    whose answer was changed, or missing, after the seals were written)."""
    with open(answers_path) as f:
        answers = json.load(f)
    with open(os.path.join(logs_dir, SEALS_FILE)) as f:
        seals = json.load(f)
    out = {}
    for case_id, seal in seals.items():
        if case_id not in answers:
            raise ValueError(f"{answers_path}: no answer for {case_id}, which {SEALS_FILE} seals")
        a = answers[case_id]
        if _digest(a["answer"], a["salt"]) != seal:
            raise ValueError(f"{answers_path}: the answer of {case_id} does not match its seal in "
                             f"{os.path.join(os.fspath(logs_dir), SEALS_FILE)} (changed after the seals were written)")
        out[case_id] = a["answer"]
    return out
