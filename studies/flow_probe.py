"""How much of the flow noise the in-situ view shows, and how late: a linear probe.

The flow oracle (diwbench/control/flow_oracle.py) cancels the noise by reading each step's flow
factor; a controller that sees only the observation must infer it from the bead already laid.
This probe measures what the view offers such a controller. The path planner prints slices
under the task's flow noise (constant speed, so a bead's width follows the flow alone), and
after every step the view's bead width is measured column by column behind the nozzle:

    x_t[c] = covered pixels of column c within `band_mm` of the path x pixel size    (mm)

for the columns behind the masked centre (the bead laid in the last ~5 steps); with
`measure="area"` (a height view only), the column's cross-section instead, the sum of its
heights x pixel size (mm^2), which sees the bead's height as well as its width. A ridge
regression fitted on half the prints predicts the log flow factor k steps back from x_t,

    view:   log f[t + 1 - k]  ~  x_t            k = 0 (the coming step: what the oracle reads),
                                                   1 (the step just taken), ..., max_lag

and its R^2 on the other half says how well the view shows the factor of each lag. Next to it,
the same regression on the true factors of the steps K and more back (the delayed oracle's
information, `flow_oracle --delay-steps K`),

    reader: log f[t + 1]  ~  log f[t + 1 - K - j], j = 0 .. history - 1,

gives, per delay K, how well a perfect reader K steps late could predict the coming factor.
The view's R^2 for k = 0 placed on the readers' curve is the view's worth in steps of delay
("equivalent_delay_steps").

The view's regression is repeated apart on the straight stretches of the path and where it
turns (`heading_change`), since a fixed band behind the nozzle holds the bead only where the
path runs straight. `along="path"` (`--along path`) reads the bead across the path itself
instead, at every 0.125 mm behind the nozzle (`path_profile`), so that it follows the bead
around turns. The regressions are linear, so a nonlinear reader (a policy) may do
better than the view's figure; it is a measure of what is plainly there, not a ceiling.

    python -m studies.flow_probe --task Outline-Noisy-v0 --split train --slices 16 --json OUT --png OUT

Outline tasks (one bead in the band); with a height view the channel is thresholded at the
env's coverage height first, as the width-feedback law does. Linear least squares in numpy:
a few hundred features and some thousand samples need nothing more.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.data.splits import canonical_split

DEFAULT_MAX_LAG = 8
DEFAULT_HISTORY = 8
DEFAULT_BAND_MM = 0.5
MEASURES = ("width", "area")
ALONG = ("columns", "path")  # where the bead is read: view columns behind the nozzle, or across the path
VIEW_STEPS = 6  # control steps of bead the view shows behind the nozzle (1.75 mm / 0.315 mm, rounded up)
STRAIGHT_RAD = 0.05  # a view is "straight" where the travel turned less than this over VIEW_STEPS (rad)
RIDGE = 1e-3  # ridge strength relative to the mean feature variance (features are standardised)


def rear_columns_mask(band_mm: float = DEFAULT_BAND_MM) -> tuple[np.ndarray, np.ndarray]:
    """(row mask (84,) 0/1, column indices (C,)): the view rows within `band_mm` (mm) of the
    path and the C columns behind the masked centre (along travel, u < 0): the width-feedback
    law's window (`width_feedback.window_mask`) stretched to the view's rear edge."""
    from diwbench.control.width_feedback import window_mask
    from diwbench.envs.observation import VIEW_MM

    window = window_mask(window_mm=VIEW_MM / 2, band_mm=band_mm)
    return window.any(axis=1).astype(np.float32), np.flatnonzero(window.any(axis=0))


def _checked_measure(env, measure: str) -> float | None:
    """The env's coverage level in view units (None: a coverage view), once `measure` is known
    to suit the view; ValueError naming it otherwise."""
    from diwbench.control.width_feedback import _coverage_level

    if measure not in MEASURES:
        raise ValueError(f"measure must be one of {list(MEASURES)}, got {measure!r}")
    level = _coverage_level(env)
    if measure == "area" and level is None:
        raise ValueError("measure 'area' needs a height view (--env deposit_view=height): a coverage view is 0/1")
    return level


def column_profile(env, band_mm: float = DEFAULT_BAND_MM, measure: str = "width"):
    """per_step function for `print_slices`: (N, C) per view column behind the nozzle, within
    `band_mm` of the path, from the batched state's observations: the bead's width (mm,
    "width") or its cross-section (mm^2, "area", height views only)."""
    from diwbench.envs.observation import PIXELS_KEY, VIEW_MM, VIEW_PIXELS

    level = _checked_measure(env, measure)
    rows, cols = rear_columns_mask(band_mm)
    scale = VIEW_MM / VIEW_PIXELS * (env.height_scale_mm if measure == "area" else 1.0)
    rows_j, cols_j = jnp.asarray(rows), jnp.asarray(cols)

    def profile(state) -> jax.Array:
        deposit = state.obs[PIXELS_KEY][..., 0]  # (N, 84, 84), rows v, columns u
        if level is not None and measure == "width":
            deposit = (deposit > level).astype(jnp.float32)
        covered = jnp.einsum("nrc,r->nc", deposit, rows_j)[:, cols_j]
        return covered * scale

    return profile


def path_profile(env, band_mm: float = DEFAULT_BAND_MM, measure: str = "width"):
    """per_step function for `print_slices`: (N, D) the bead read across the path itself at the
    `bead_profile.profile_distances_mm` behind the nozzle (`diwbench.envs.bead_profile`), from the batched
    state's observations: its width (mm, "width") or cross-section (mm^2, "area", height
    views). Unlike `column_profile`'s band fixed behind the nozzle, it follows the path around
    turns, taking the path from the env's routes (the plan, which the view's path channel shows)."""
    from diwbench.envs import route as route_lib
    from diwbench.envs.bead_profile import bead_profile
    from diwbench.envs.observation import PIXELS_KEY

    level = _checked_measure(env, measure)
    threshold = level if measure == "width" else None
    scale = env.height_scale_mm if measure == "area" else 1.0

    def one(channel, route, s, nozzle_xy):
        heading = route_lib.heading_at(route, s)  # the view's, as the env turns it
        return bead_profile(channel, route, s, nozzle_xy, heading, band_mm=band_mm, threshold=threshold, scale=scale)

    def profile(state) -> jax.Array:
        ps = state.pipeline_state
        routes = route_lib.take(env.routes, ps.slice_index)  # (N, ...) each
        return jax.vmap(one)(state.obs[PIXELS_KEY][..., 0], routes, ps.s, ps.sim.nozzle_pos[:, :2])

    return profile


def ridge_r2(x_train, y_train, x_test, y_test, ridge: float = RIDGE) -> float:
    """R^2 on (x_test, y_test) of a ridge regression with intercept fitted on (x_train,
    y_train); x: (n, p), y: (n,). Features are standardised on the training set; the penalty is
    `ridge` x n_train on each standardised coefficient. NaN if y_test does not vary."""
    x_train, x_test = np.asarray(x_train, np.float64), np.asarray(x_test, np.float64)
    y_train, y_test = np.asarray(y_train, np.float64), np.asarray(y_test, np.float64)
    if x_train.ndim != 2 or x_test.ndim != 2 or x_train.shape[1] != x_test.shape[1] \
            or y_train.shape != (x_train.shape[0],) or y_test.shape != (x_test.shape[0],):
        raise ValueError(f"expected x (n, p) and y (n,), got {x_train.shape}, {y_train.shape}, "
                         f"{x_test.shape}, {y_test.shape}")
    if len(y_train) < 2 or len(y_test) < 2:
        raise ValueError(f"need at least 2 training and 2 test samples, got {len(y_train)} and {len(y_test)}")
    mu, sd = x_train.mean(axis=0), x_train.std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    a, b = (x_train - mu) / sd, (x_test - mu) / sd
    ym = y_train.mean()
    coef = np.linalg.solve(a.T @ a + ridge * len(a) * np.eye(a.shape[1]), a.T @ (y_train - ym))
    resid = y_test - (b @ coef + ym)
    ss = np.sum((y_test - y_test.mean()) ** 2)
    return float(1.0 - np.sum(resid**2) / ss) if ss > 0 else float("nan")


def heading_change(nozzle_xyz, steps_back: int = VIEW_STEPS) -> np.ndarray:
    """(N, T) |change of the travel direction| (rad) over the `steps_back` moves before each
    step's end, from the nozzle positions (N, T, 3) mm after each step (`print_slices`); 0
    where there are fewer moves. The default spans the bead the view shows behind the nozzle."""
    xyz = np.asarray(nozzle_xyz, np.float64)
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise ValueError(f"nozzle_xyz must be (N, T, 3), got {xyz.shape}")
    d = np.diff(xyz[..., :2], axis=1)  # (N, T - 1) moves; the heading of move t ends at step t + 1
    heading = np.unwrap(np.arctan2(d[..., 1], d[..., 0]), axis=1)
    out = np.zeros(xyz.shape[:2])
    if heading.shape[1] > steps_back:
        out[:, steps_back + 1:] = np.abs(heading[:, steps_back:] - heading[:, :-steps_back])
    return out


def probe(widths, flow_factor, steps, max_lag: int = DEFAULT_MAX_LAG, history: int = DEFAULT_HISTORY,
          ridge: float = RIDGE, turn_rad=None, straight_rad: float = STRAIGHT_RAD, frames: int = 1) -> dict[str, Any]:
    """The two regressions of the module doc on one set of prints.

    widths: (N, T, C) column widths after each step (mm); flow_factor: (N, T) the factor of each
    step; steps: (N,) steps each print took. Sample (i, t) is the view after step t of print i,
    kept where the coming step t + 1 is part of the print, every factor the regressions read
    (t + 1 - max_lag - history + 1 .. t + 1) is known and > 0. Prints of even index train, odd
    ones test. Returns "view_r2" (max_lag + 1,) per lag k, "reader_r2" (max_lag,) per delay
    K = 1..max_lag, "log_factor_std" (the coming factor's spread), "feature_mean" and
    "feature_std" (the mean and the mean per-column spread of x), "equivalent_delay_steps" (the delay at which the readers' R^2 falls to the
    view's at k = 0, linearly interpolated; 0 if the view beats the 1-step reader, max_lag if no
    reader is that poor, which "equivalent_delay_is_lower_bound" then says), and the sample counts. With `turn_rad` (N, T), the heading change
    behind each view (`heading_change`), the view's regression is also fitted and tested apart
    on the straight samples (turn < straight_rad) and the turning ones: "straight" and
    "turning", each {"view_r2", "n_train", "n_test"}, or an "error" where one has too few. With
    `frames` = M > 1, the features are the profiles of this view and the M - 1 before it (a
    reader with M views of memory; samples start at t = M - 1)."""
    w = np.asarray(widths, np.float64)
    f = np.asarray(flow_factor, np.float64)
    n = np.asarray(steps).reshape(-1)
    if w.ndim != 3 or f.shape != w.shape[:2] or n.shape != (w.shape[0],):
        raise ValueError(f"widths must be (N, T, C), flow_factor (N, T) and steps (N,), got "
                         f"{w.shape}, {f.shape}, {n.shape}")
    for name, value, lo in (("max_lag", max_lag, 1), ("history", history, 1), ("frames", frames, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    if w.shape[0] < 2:
        raise ValueError(f"need at least 2 prints (one to fit, one to test), got {w.shape[0]}")
    logf = np.log(np.where(f > 0, f, 1.0))
    span = max_lag + history  # factors t + 2 - span .. t + 1 are read for sample t
    t = np.arange(f.shape[1] - 1)
    no_flow = np.concatenate([np.zeros((f.shape[0], 1), int), np.cumsum(f <= 0, axis=1)], axis=1)
    in_window = no_flow[:, t + 2] - no_flow[:, np.maximum(t + 2 - span, 0)]  # steps without flow read
    usable = (t >= max(span - 1, frames) - 1)[None, :] & (t[None, :] <= n[:, None] - 2) & (in_window == 0)
    ii, tt = np.nonzero(usable)  # print by print, step by step
    train = ii % 2 == 0
    if train.sum() < 2 or (~train).sum() < 2:
        raise ValueError(f"too few usable steps to fit and test ({int(train.sum())}, {int((~train).sum())}): "
                         "print longer slices or more of them")
    x = np.concatenate([w[ii, tt - m] for m in range(frames)], axis=1)  # this view's profile, then older ones
    view = [ridge_r2(x[train], logf[ii, tt + 1 - k][train], x[~train], logf[ii, tt + 1 - k][~train], ridge)
            for k in range(max_lag + 1)]
    target = logf[ii, tt + 1]
    reader = []
    for d in range(1, max_lag + 1):
        past = np.stack([logf[ii, tt + 1 - d - j] for j in range(history)], axis=1)
        reader.append(ridge_r2(past[train], target[train], past[~train], target[~train], ridge))
    return {"view_r2": view, "reader_r2": reader, "lags": list(range(max_lag + 1)),
            "log_factor_std": float(target.std()), "feature_std": float(x.std(axis=0).mean()),
            "feature_mean": float(x.mean()),
            "delays": list(range(1, max_lag + 1)), "equivalent_delay_steps": _equivalent_delay(view[0], reader),
            "equivalent_delay_is_lower_bound": bool(view[0] < reader[-1]),
            "n_train": int(train.sum()), "n_test": int((~train).sum()), "n_features": int(x.shape[1]), "frames": int(frames),
            "history": int(history), **_by_path_shape(x, logf, ii, tt, train, max_lag, ridge, turn_rad,
                                                       straight_rad, w.shape[:2])}


def _by_path_shape(x, logf, ii, tt, train, max_lag, ridge, turn_rad, straight_rad, shape) -> dict[str, Any]:
    if turn_rad is None:
        return {}
    turn = np.asarray(turn_rad, np.float64)
    if turn.shape != shape:
        raise ValueError(f"turn_rad must be (N, T) = {shape}, got {turn.shape}")
    straight = turn[ii, tt] < straight_rad
    out: dict[str, Any] = {"straight_rad": straight_rad}
    for name, keep in (("straight", straight), ("turning", ~straight)):
        a, b = keep & train, keep & ~train
        if a.sum() < 2 * x.shape[1] or b.sum() < 2:  # (fewer samples than twice the features: no fit)
            out[name] = {"error": f"too few samples ({int(a.sum())} to fit, {int(b.sum())} to test)"}
            continue
        out[name] = {"view_r2": [ridge_r2(x[a], logf[ii, tt + 1 - k][a], x[b], logf[ii, tt + 1 - k][b], ridge)
                                 for k in range(max_lag + 1)], "n_train": int(a.sum()), "n_test": int(b.sum())}
    return out


def _equivalent_delay(r2: float, reader: list[float]) -> float:
    """Where the readers' R^2 (delays 1, 2, ...) first falls to r2, linearly interpolated."""
    if r2 >= reader[0]:
        return 0.0 if r2 > reader[0] else 1.0
    for d in range(1, len(reader)):
        if reader[d] <= r2:
            return float(d + (reader[d - 1] - r2) / (reader[d - 1] - reader[d]))
    return float(len(reader))


def run_probe(task: str = "Outline-Noisy-v0", split: str = "train", max_slices: int | None = 16, seed: int = 0,
              max_lag: int = DEFAULT_MAX_LAG, history: int = DEFAULT_HISTORY, band_mm: float = DEFAULT_BAND_MM,
              measure: str = "width", png: str | None = None, console=None, progress: bool = True,
              env_overrides: dict[str, Any] | None = None, frames: int = 1, along: str = "columns") -> dict[str, Any]:
    """Print `split` of `task` with the path planner under flow noise draw `seed` and probe the
    views (module doc). JSON-ready result."""
    from rich.console import Console

    from diwbench.evaluation.rollout import print_slices, progress_bar
    from studies.common import noisy_split, study_header

    env, idx, planner = noisy_split(task, split, max_slices, env_overrides)
    if env.task != "outline":
        raise ValueError(f"task {task!r} is an {env.task} task: the probe reads one bead, outline tasks only")
    if along not in ALONG:
        raise ValueError(f"along must be one of {list(ALONG)}, got {along!r}")
    profile = column_profile if along == "columns" else path_profile
    per_step = profile(env, band_mm, measure)  # (checks measure against the view before printing)
    console = console or Console(stderr=True)
    console.print(f"[bold]flow probe[/bold] {task} {canonical_split(split)}: planner, {len(idx)} slices")
    with progress_bar(console, int(env.episode_limit), len(idx), enabled=progress) as on_chunk:
        res = print_slices(env, planner, idx, jax.random.PRNGKey(seed), on_chunk=on_chunk,
                           per_step=per_step)
    out = probe(res["per_step"], res["flow_factor"], res["steps"], max_lag, history,
                turn_rad=heading_change(res["nozzle_xyz"]), frames=frames)
    result = {**study_header(task, env, canonical_split(split), seed, len(idx), env_overrides), "band_mm": band_mm, "measure": measure, "along": along,
              "deposit_view": env.deposit_view, **out}
    if png:
        plot_probe(result, png)
        result["png"] = png
    return result


def _delay_text(result: dict[str, Any]) -> str:
    more = "more than " if result["equivalent_delay_is_lower_bound"] else ""
    return f"{more}{result['equivalent_delay_steps']:.1f} steps"


def plot_probe(result: dict[str, Any], path: str) -> None:
    """R^2 of the view per lag and of the delayed readers per delay, one plot. PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(result["lags"], result["view_r2"], "o-", label="view -> log factor k steps back")
    for name, style in (("straight", "^-"), ("turning", "v-")):
        if "view_r2" in result.get(name, {}):
            ax.plot(result["lags"], result[name]["view_r2"], style, ms=4, lw=0.8, label=f"view, {name} path only")
    ax.plot(result["delays"], result["reader_r2"], "s--", label="true factors >= K back -> coming factor")
    ax.axhline(result["view_r2"][0], color="grey", lw=0.8, ls=":")
    ax.set_xlabel("lag k / reader delay K (control steps of 0.315 mm)")
    ax.set_ylabel("R$^2$ on held-back prints")
    ax.set_title(f"{result['task']} {result['split']}, {result['deposit_view']} view, {result['measure']} "
                 f"along {result.get('along', 'columns')}: "
                 f"worth a reader {_delay_text(result)} late", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    from diwbench.cli.arguments import env_override
    from diwbench.jsonio import add_json_argument

    p = argparse.ArgumentParser(prog="python -m studies.flow_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="Outline-Noisy-v0")
    p.add_argument("--split", default="train", help="train (default), heldout or all")
    p.add_argument("--slices", type=int, default=16, help="first N slices of the split (at least 2)")
    p.add_argument("--seed", type=int, default=0, help="flow noise draw")
    p.add_argument("--max-lag", type=int, default=DEFAULT_MAX_LAG, help="largest lag / reader delay (steps)")
    p.add_argument("--history", type=int, default=DEFAULT_HISTORY, help="past factors a reader regresses on")
    p.add_argument("--frames", type=int, default=1, help="views a reader regresses on: this one and the M - 1 before")
    p.add_argument("--band-mm", type=float, default=DEFAULT_BAND_MM, help="half-width of the band around the path")
    p.add_argument("--measure", default="width", choices=MEASURES,
                   help="per column: bead width (mm) or, with a height view, cross-section (mm^2)")
    p.add_argument("--along", default="columns", choices=ALONG,
                   help="read the bead per view column behind the nozzle, or across the path itself "
                        "(following it around turns)")
    p.add_argument("--env", action="append", default=[], type=env_override, metavar="KEY=VALUE")
    add_json_argument(p)
    p.add_argument("--png", metavar="OUT", help="figure of the probe's R^2 by lag")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    from diwbench.jsonio import emit_json

    args = build_parser().parse_args(argv)
    console = Console(stderr=True)
    try:
        result = run_probe(args.task, args.split, args.slices, args.seed, args.max_lag, args.history, args.band_mm,
                           args.measure, args.png, console, not args.no_progress, dict(args.env),
                           args.frames, args.along)
    except (ValueError, KeyError) as e:
        console.print(f"[red]error:[/red] {e.args[0] if e.args else e}")
        return 2
    emit_json(args.json, result)
    shapes = "; ".join(f"{k} {result[k]['view_r2'][0]:.3f} ({result[k]['n_test']} test samples)"
                       for k in ("straight", "turning") if "view_r2" in result.get(k, {}))
    console.print(f"view R^2 for the coming factor {result['view_r2'][0]:.3f}, for the step just taken "
                  f"{result['view_r2'][1]:.3f}; a perfect reader 1 step late {result['reader_r2'][0]:.3f}: "
                  f"the view is worth a reader {_delay_text(result)} late"
                  + (f"; on the path's straight stretches and turns: {shapes}" if shapes else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
