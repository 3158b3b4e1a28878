"""`explain_mismatch`: locate where recordings and the simulator differ, fit every effect of the
library (and pairs of them), and name the one that explains it, or "none", or "unexplained".

    out = explain_mismatch([read_print_log("logs/print.mcap")])
    out["verdict"], out["named"]           # "named", ["pressure_lag"]
    out["model"]["params"]                 # {"pressure_lag_s": 0.81}, with out["model"]["ci"]

The stages, each a batched replay of the recordings (`diwbench.mismatch.replay`):

1. the nominal replay, replays with the particles' chance redrawn (the floor and spread of the
   residual under chance, `choose`) and one probe replay per physics parameter (the fits'
   first Jacobian), in one batch; the located mismatch (`locate`);
2. if the nominal replay is above the floor: every effect fitted on each half of the steps and
   scored on the other (`fit`); effects whose first, linear step explains little next to the
   best one's are screened out before their further rounds (`prune`);
3. the floor measured again at each model that beats chance (its own fitted values); where no
   single effect reaches its floor (the simplest model that does is named), pairs of the best
   one with the `pairs` effects whose linear step explains most of what it leaves (a forward
   selection); and the choice (`choose`).
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from diwbench.mismatch import choose as choose_lib
from diwbench.mismatch import locate
from diwbench.mismatch.fit import ITERATIONS, WINDOW, CameraFitter, FoldFit, Model, PhysicsFitter, Rows, interval
from diwbench.mismatch.library import LIBRARY, effect_names
from diwbench.mismatch.recordings import prepare
from diwbench.mismatch.replay import N_BLOCKS, Column, Replayer

CHANCE = 4
"""Replays with the particles' chance redrawn, per recording, at the nominal (and CHANCE - 1 at
each model that beats chance)."""
PRUNE = 0.1
"""A physics effect whose linear first step explains less than this share of what the best
one's does is not fitted further."""
PAIRS = 3
"""The best single effect is paired with this many others (those that would explain most of what
it leaves)."""
FLOOR_SPREAD = 2.0
"""A model's own floor is measured only if its held-out residual is within this factor of the
floor threshold at the nominal (a model's floor grows with the material laid, but not by more)."""


def explain_mismatch(logs, *, env=None, effects=None, pairs: int = PAIRS, iterations: int = ITERATIONS,
                     window: int = WINDOW, chance: int = CHANCE, prune: float = PRUNE, batch: int | None = None,
                     floor_factor: float | None = None, reference=None,
                     on_progress: Callable[[str, int], None] | None = None) -> dict[str, Any]:
    """Explain the mismatch of `logs` (a PrintLog or a list of them: prints of one task) against
    the simulator (module docstring). env: replaces the env the logs' metadata name; effects:
    the library's names to try (default: all); pairs: how many of the best single effects pair
    up (0: none); chance: replays with redrawn chance (>= 2); floor_factor: see `choose` (default: by the logs' source,
    or the reference's); reference: prints of the same printer and task believed nominal (PrintLogs), or their
    `diwbench.mismatch.reference.calibrate` result: the replays start from the physics they need, the floor factor
    is theirs, and a fitted parameter is reported as the print's change from them (`model["params"]`; the totals in
    `model["task_effects"]`); on_progress(stage, replays)."""
    t_start = time.perf_counter()
    logs = [logs] if not isinstance(logs, (list, tuple)) else list(logs)
    ref = None
    if reference is not None:
        from diwbench.mismatch import reference as reference_lib

        if isinstance(reference, (list, tuple)):
            reference = reference_lib.calibrate(list(reference), batch=batch)
        ref = reference_lib.check_reference(reference, str(logs[0].metadata.get("task")))
        if floor_factor is None:
            floor_factor = ref["floor_factor"]
    ref_effects = dict(ref["effects"]) if ref is not None else {}
    if floor_factor is None:
        floor_factor = choose_lib.floor_factor_for(log.source for log in logs)
    if int(chance) < 2 or int(iterations) < 0 or int(window) < 1 or int(pairs) < 0 or not floor_factor > 0:
        raise ValueError(f"explain_mismatch: chance must be >= 2, iterations >= 0, window >= 1, pairs >= 0 and "
                         f"floor_factor > 0; got {chance}, {iterations}, {window}, {pairs} and {floor_factor}")
    names = effect_names(effects)
    env, recs = prepare(logs, env)
    n = len(recs)
    rp = Replayer(env, recs, batch, base=ref_effects)
    rows = Rows.of(recs, N_BLOCKS ** 2, window)
    stage = ["replaying"]

    def run(cols):
        return rp.run(cols, on_call=(lambda k: on_progress(stage[0], k)) if on_progress else None)

    physics = [Model((nm,), ref_effects) for nm in names if not LIBRARY[nm].rendered]
    camera = [Model((nm,), ref_effects) for nm in names if LIBRARY[nm].rendered]
    # 1. nominal, chance and probes, in one batch
    nominal_cols = [Column.of(i) for i in range(n)]
    chance_cols = [[Column.of(i, chance=j) for i in range(n)] for j in range(1, chance)]
    probe_cols = []
    for m in physics:
        for k in range(m.n_params):
            u = m.to_u(m.off)
            u[k] = m.to_u(m.probe)[k]
            probe_cols += [Column.of(i, m.values(m.to_theta(u))) for i in range(n)]
    stage[0] = "nominal, chance and probe replays"
    run(nominal_cols + [c for cc in chance_cols for c in cc] + probe_cols)
    base = run(nominal_cols)
    r0 = rows.vector(base)
    chance_r = [rows.vector(run(cc)) for cc in chance_cols]
    M = rows.M
    R0 = float(np.sum(r0 ** 2) / M)
    floor = float(np.mean([np.sum((rj - r0) ** 2) / M for rj in chance_r]))
    sd = float(np.std([R0] + [np.sum(rj ** 2) / M for rj in chance_r], ddof=1))
    chance_e = [rj - r0 for rj in chance_r]
    feats = [locate.step_features(env, rec, b) for rec, b in zip(recs, base)]
    blocks = locate.block_features(env, recs, base, feats)
    sig_obs = locate.signature(r0, blocks)
    sig_sd = np.asarray([np.nanstd([locate.signature(e, blocks)[k] for e in chance_e]) for k in range(len(sig_obs))])
    sig_sd = sig_sd / np.sqrt(2.0)
    located = _located(env, recs, base, feats, blocks, r0, sig_obs, sig_sd, rows)
    result: dict[str, Any] = {
        "recordings": [r.path for r in recs], "task": recs[0].log.metadata.get("task"), "slices": [r.index for r in recs],
        "steps": [r.T for r in recs], "effects_tried": names, "located": located,
        "nominal": {"residual": R0, "floor": floor, "chance_sd": sd, "floor_threshold": floor_factor * floor,
                    "material_difference": float(np.mean([b.material.mean() for b in base]))},
        "settings": {"window": window, "iterations": iterations, "chance": chance, "pairs": pairs, "prune": prune,
                     "floor_factor": floor_factor, "z_chance": choose_lib.Z_CHANCE,
                     "min_improvement": choose_lib.MIN_IMPROVEMENT, "pair_improvement": choose_lib.PAIR_IMPROVEMENT,
                     "tie_z": choose_lib.TIE_Z},
        "candidates": [], "screened_out": {}, "verdict": "none", "named": [], "model": None,
        "reference": ({k: v for k, v in ref.items() if not str(k).startswith("_")} if ref is not None else None),
    }
    ctx = {"env": env, "recs": recs, "rows": rows, "r0": r0, "R0": R0, "floor": floor, "sd": sd, "chance_e": chance_e,
           "blocks": blocks, "sig_obs": sig_obs, "sig_sd": sig_sd, "run": run, "n": n, "chance": chance,
           "floor_factor": floor_factor}
    if choose_lib.nothing_to_explain(R0, floor, floor_factor):
        return _finish(result, rp, t_start, base, ctx)

    # 2. single effects
    fitter = PhysicsFitter(rows, run, n, base)
    J0 = fitter.probe_jacobians(physics)
    keep = _screen(physics, J0, r0, prune, result)
    stage[0] = "fitting single effects"
    fits: dict[str, list[FoldFit]] = {}
    if keep:
        fits.update(fitter.fit({(m.label, f): (m, m.off, J0[m.label]) for m in keep for f in (0, 1)},
                               iterations=iterations))
    cam = CameraFitter(env, rows, recs, base) if camera else None
    for m in camera:
        fits[m.label] = cam.fit(m)
    models = {m.label: m for m in keep + camera}
    cands = [_candidate(models[k], f, ctx) for k, f in fits.items()]
    stage[0] = "floors of the models that beat chance"
    _floors(cands, ctx)
    for c in cands:
        choose_lib.qualify(c, R0, sd, floor, floor_factor=floor_factor)
    named = choose_lib.pick(cands, sd)

    # 3. pairs, where no single effect reaches its floor (the simplest model that does is named)
    best_single = min((c["heldout"] for c in cands), default=R0)
    if pairs > 0 and named is None and cands:
        best = min(cands, key=lambda c: c["heldout"])
        every = {**{m.label: m for m in physics}, **models}  # the screened-out ones too
        partners = _partners(best, every, fits, J0, pairs)
        if partners and R0 - best["heldout"] > choose_lib.Z_CHANCE * sd:
            stage[0] = "fitting pairs of effects"
            pair_c = _fit_pairs(best["label"], partners, fits, every, J0, fitter, cam, ctx, iterations)
            _floors(pair_c, ctx)
            for c in pair_c:
                choose_lib.qualify(c, R0, sd, floor, best_single=best_single, floor_factor=floor_factor)
            cands += pair_c
            named = choose_lib.pick(cands, sd)
    result["candidates"] = sorted(cands, key=lambda c: c["heldout"])
    if named is not None:
        result.update(verdict="named", named=list(named["names"]), model=_model_summary(named, ref_effects))
    else:
        result["verdict"] = "unexplained"
        best = result["candidates"][0] if result["candidates"] else None
        r_left = best["_r"] if best is not None else r0
        mean, count = locate.bed_map(r_left, blocks, env.sim.config.bed_size_mm)
        result["unexplained"] = {
            "residual": best["heldout"] if best else R0, "best_candidate": best["label"] if best else None,
            "floor_threshold": floor_factor * floor,
            "where": locate.regions(mean, count), "worst_steps": _worst_steps(r_left, rows, recs, feats),
            "signature": _signature_table(locate.signature(r_left, blocks), sig_sd),
        }
    return _finish(result, rp, t_start, base, ctx)


def _screen(physics, J0, r0, prune, result) -> list[Model]:
    """The physics models worth fitting further: each one's linear first step on every row,
    kept if it explains at least `prune` of the best one's (the rest in result["screened_out"])."""
    from diwbench.mismatch.fit import _ls_step

    gains = {}
    sse0 = float(np.sum(r0 ** 2))
    for m in physics:
        lo, hi = m.u_bounds()
        u = m.to_u(m.off)
        du = _ls_step(J0[m.label], r0, u, lo, hi, np.ones(r0.shape, bool))
        gains[m.label] = sse0 - float(np.sum((r0 + J0[m.label] @ du) ** 2))
    top = max(gains.values(), default=0.0)
    keep = [m for m in physics if top > 0 and gains[m.label] >= prune * top]
    result["screened_out"] = {m.label: {"linear_gain": gains[m.label] / max(sse0, 1e-30)} for m in physics
                              if m not in keep}
    return keep


def _candidate(model: Model, folds: list[FoldFit], ctx) -> dict[str, Any]:
    """A fitted model's entry: held-out and training residuals, parameters, signature."""
    rows, r0 = ctx["rows"], ctx["r0"]
    r_cv = np.where(rows.fold == 1, folds[0].r, folds[1].r)  # A's fit on B's rows, B's on A's
    M = rows.M
    train = (folds[0].sse_train + folds[1].sse_train) / M
    u = 0.5 * (model.to_u(folds[0].theta) + model.to_u(folds[1].theta))
    theta = model.to_theta(u)
    pred = locate.signature(r0 - r_cv, ctx["blocks"])
    sim = locate.signature_similarity(pred, ctx["sig_obs"], ctx["sig_sd"])
    J = 0.5 * (folds[0].J + folds[1].J)
    half = interval(model, theta, J, r_cv, rows, ctx["chance_e"])
    spread = 0.5 * np.abs(folds[0].theta - folds[1].theta)
    # the halves' disagreement and how far the fits were from converged widen the interval
    resolution = np.max([f.resolution if f.resolution is not None else np.zeros(model.n_params) for f in folds], axis=0)
    ci = np.sqrt(half ** 2 + (1.96 * spread) ** 2 + resolution ** 2)
    return {"label": model.label, "names": list(model.names), "n_params": model.n_params, "model": model,
            "params": dict(zip(model.params, map(float, theta))), "ci": dict(zip(model.params, map(float, ci))),
            "fold_params": [dict(zip(model.params, map(float, f.theta))) for f in folds],
            "train": float(train), "heldout": float(np.sum(r_cv ** 2) / M),
            "improvement": float(1.0 - np.sum(r_cv ** 2) / max(np.sum(r0 ** 2), 1e-30)),
            "signature_similarity": sim, "rendered": model.rendered, "_r": r_cv, "_folds": folds,
            "kind": sorted({LIBRARY[nm].kind for nm in model.names})}


def _floors(cands, ctx) -> None:
    """The floor and replay at each candidate's fitted values, for those that beat chance."""
    R0, sd, rows, n = ctx["R0"], ctx["sd"], ctx["rows"], ctx["n"]
    # only where the floor could be reached: a model's floor stays within a factor FLOOR_SPREAD
    # of the nominal's (it grows with the material laid)
    reach = FLOOR_SPREAD * ctx["floor_factor"] * ctx["floor"]
    todo = [c for c in cands if R0 - c["heldout"] > choose_lib.Z_CHANCE * sd
            and R0 - c["heldout"] > choose_lib.MIN_IMPROVEMENT * R0 and c["heldout"] <= reach]
    if not todo:
        return
    k = max(2, ctx["chance"] - 1)
    cols = []
    for c in todo:
        v = c["model"].values(np.asarray(list(c["params"].values())))
        c["_cols"] = [[Column.of(i, v, chance=j) for i in range(n)] for j in range(k)]
        cols += [x for cc in c["_cols"] for x in cc]
    ctx["run"](cols)
    for c in todo:
        rr = [rows.vector(ctx["run"](cc)) for cc in c["_cols"]]
        c["floor"] = float(np.mean([np.sum((a - rr[0]) ** 2) / rows.M for a in rr[1:]]))
        c["residual_all_steps"] = float(np.sum(rr[0] ** 2) / rows.M)
        c["_replay"] = ctx["run"](c["_cols"][0])


def _partners(best, models, fits, J0, k) -> list[str]:
    """The `k` effects that would explain most of what the best single effect leaves: each one's
    linear step (its Jacobian: from its fit, or its probes if it was screened out) on the best
    one's held-out residual, a forward selection's screen."""
    from diwbench.mismatch.fit import _ls_step

    r = best["_r"]
    sse = float(np.sum(r ** 2))
    gains = {}
    for label, m in models.items():
        if len(m.names) != 1 or label == best["label"]:
            continue
        J = fits[label][0].J if label in fits else J0.get(label)
        if J is None:
            continue
        lo, hi = m.u_bounds()
        du = _ls_step(J, r, m.to_u(m.off), lo, hi, np.ones(r.shape, bool))
        gains[label] = sse - float(np.sum((r + J @ du) ** 2))
    return [n for n, g in sorted(gains.items(), key=lambda kv: -kv[1]) if g > 0][:k]


def _start(fits, J0, m: Model, f: int):
    """(theta, J) a pair starts from for effect m on fold f: its single fit, or off and its probes."""
    if m.label in fits:
        return fits[m.label][f].theta, fits[m.label][f].J
    return m.off, J0[m.label]


def _fit_pairs(first, partners, fits, models, J0, fitter: PhysicsFitter, cam, ctx, iterations) -> list[dict]:
    """The pairs of effect `first` with each of `partners`, fitted from their single fits (module
    docstring): two physics effects by batched replays together; a physics and a camera effect
    by the physics part's replays with the camera held, then the camera refitted on them; two
    camera effects on the nominal replay's re-rendering."""
    out = []
    starts, extra, mixed = {}, {}, []
    for other in partners:
        a, b = models[first], models[other]
        pair = Model(a.names + b.names, a.base)
        phys = [m for m in (a, b) if not m.rendered]
        cams = [m for m in (a, b) if m.rendered]
        if not phys:
            out.append(_candidate(pair, cam.fit(pair), ctx))
        elif not cams:
            for f in (0, 1):
                (ta, Ja), (tb, Jb) = _start(fits, J0, a, f), _start(fits, J0, b, f)
                starts[(pair.label, f)] = (pair, np.concatenate([ta, tb]), np.concatenate([Ja, Jb], axis=1))
            models[pair.label] = pair
        else:
            p, c = phys[0], cams[0]
            label = p.label + "|" + pair.label
            cam_values = c.values(0.5 * (fits[c.label][0].theta + fits[c.label][1].theta))
            for f in (0, 1):
                theta, J = _start(fits, J0, p, f)
                starts[(label, f)] = (_Relabel(p, label), theta, J)
            extra[label] = cam_values
            mixed.append((pair, p, c))
    if starts:
        res = fitter.fit(starts, iterations=max(1, iterations - 1), extra=extra)
        for label, folds in res.items():
            if "|" not in label:
                out.append(_candidate(models[label], folds, ctx))
        for pair, p, c in mixed:
            folds = res[p.label + "|" + pair.label]
            both = []
            for f in (0, 1):
                cf = CameraFitter(ctx["env"], ctx["rows"], ctx["recs"], folds[f].results).fit(c)[f]
                first_is_physics = pair.names[0] == p.names[0]
                theta = np.concatenate([folds[f].theta, cf.theta] if first_is_physics else [cf.theta, folds[f].theta])
                J = np.concatenate([folds[f].J, cf.J] if first_is_physics else [cf.J, folds[f].J], axis=1)
                both.append(FoldFit(theta=theta, r=cf.r, sse_train=cf.sse_train, J=J))
            out.append(_candidate(pair, both, ctx))
    return out


class _Relabel(Model):
    """A model under another label (the physics part of a physics-and-camera pair)."""

    def __init__(self, model: Model, label: str):
        super().__init__(model.names, model.base)
        self._label = label

    @property
    def label(self) -> str:
        return self._label


def _model_summary(c, base: dict[str, float] | None = None) -> dict[str, Any]:
    """The named model: its fitted parameters ("params", "ci": with a reference, the print's change
    from it, `reference.relative_to`; "fitted": the totals) and the task's effects."""
    out = {k: c[k] for k in ("label", "names", "params", "ci", "fold_params", "heldout", "train", "improvement",
                             "signature_similarity", "kind") if k in c} | {
        "floor": c.get("floor"), "floor_threshold": c.get("floor_threshold"),
        "physics": {nm: LIBRARY[nm].physics for nm in c["names"]},
        "measurement_only": all(LIBRARY[nm].kind == "measurement" for nm in c["names"]),
        "fitted": dict(c["params"]), "task_effects": {**(base or {}), **c["params"]}}
    if base:
        from diwbench.mismatch.reference import relative_to

        out["params"], out["ci"] = relative_to(c["params"], c["ci"], base)
        out["relative_to_reference"] = True
    return out


def _worst_steps(r, rows: Rows, recs, feats, top: int = 5) -> list[dict[str, Any]]:
    """The steps of largest mean squared residual (printing steps; the final settle apart)."""
    out = []
    for i, (rec, f) in enumerate(zip(recs, feats)):
        sel = rows.rec == i
        per = np.bincount(rows.step[sel], weights=r[sel] ** 2, minlength=rec.T) / rows.per_step
        for t in range(rec.T):
            out.append({"recording": i, "step": t, "residual": float(per[t]), "settle": bool(f.done[t]),
                        "t_end_s": float(f.t_end[t])})
    printing = sorted([o for o in out if not o["settle"]], key=lambda o: -o["residual"])[:top]
    return printing


def _signature_table(sig, sd) -> list[dict[str, Any]]:
    return [{"class": k, "meaning": locate.CLASSES[k], "mean_residual": None if not np.isfinite(s) else float(s),
             "z": None if not (np.isfinite(s) and d > 0) else float(s / d)}
            for k, s, d in zip(locate.CLASSES, sig, sd)]


def _located(env, recs, base, feats, blocks, r0, sig, sig_sd, rows) -> dict[str, Any]:
    """The located mismatch of the nominal replay (`locate`)."""
    from diwbench.recording.replay import VIEW_TOL

    mean, count = locate.bed_map(r0, blocks, env.sim.config.bed_size_mm)
    per_rec = []
    for i, (rec, b, f) in enumerate(zip(recs, base, feats)):
        sel = rows.rec == i
        per = np.bincount(rows.step[sel], weights=r0[sel] ** 2, minlength=rec.T) / rows.per_step
        over = np.asarray(b.absdiff) > VIEW_TOL
        printing = ~f.done
        worst = int(np.argmax(np.where(printing, per, -1.0)))
        corr = {}
        for name, x in (("time_s", f.t_end), ("run_time_s", f.run_time_s), ("speed_mm_s", f.speed_mm_s),
                        ("accel_mm_s2", f.accel_mm_s2), ("turn_deg", f.turn_deg), ("x_mm", f.x), ("y_mm", f.y)):
            ok = printing & np.isfinite(x)
            xs, ys = x[ok], np.asarray(b.material)[ok]
            corr[name] = float(np.corrcoef(xs, ys)[0, 1]) if ok.sum() > 2 and xs.std() > 0 and ys.std() > 0 else None
        per_rec.append({
            "path": rec.path, "slice": rec.index, "steps": rec.T, "per_step": per.tolist(),
            "material": np.asarray(b.material).tolist(), "view_diff": np.asarray(b.absdiff).tolist(),
            "steps_over_tolerance": int(over.sum()), "first_step_over": int(np.argmax(over)) if over.any() else None,
            "worst_step": worst, "settle_step_residual": float(per[f.done].max()) if f.done.any() else None,
            "recording_holds": "more material" if np.mean(b.material) > 0 else "less material",
            "clock": {"log_duration_s": float(rec.time_s[-1]), "replay_duration_s": float(np.asarray(b.time_s)[-1]),
                      "max_step_time_difference_s": float(np.max(np.abs(np.asarray(b.time_s) - rec.time_s)))},
            "correlation_with_material": corr, "features": f.table(),
        })
    return {"recordings": per_rec, "where": locate.regions(mean, count), "signature": _signature_table(sig, sig_sd),
            "tolerance": VIEW_TOL}


def _finish(result, rp, t_start, base, ctx) -> dict[str, Any]:
    result["replays"] = rp.replays
    result["replayer"] = {"batch": rp.batch, "steps": rp.n_steps, "compiled_calls": rp.calls}
    result["wall_s"] = time.perf_counter() - t_start
    result["_base"] = base
    result["_ctx"] = ctx
    return result


def summary(result: dict[str, Any]) -> dict[str, Any]:
    """`explain_mismatch`'s result, JSON-ready: private entries (arrays, replays) dropped and the
    per-step feature tables left out."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if not str(k).startswith("_") and not isinstance(v, Model)}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, Model):
            return x.label
        if isinstance(x, np.generic):
            return x.item()
        return x

    out = clean(result)
    for rec in out["located"]["recordings"]:
        rec.pop("features", None)
    return out
