"""Where a recording and the simulator differ, which physics the simulator leaves out, and how
much a model of it closes the gap.

    log = read_print_log("logs/print.mcap")
    out = explain_mismatch(log)          # the log's task and slice, nominal flow
    out["located"]                       # where and how the two differ
    out["best"]                          # the model that explains it, with its fitted parameters

The recorded commands are replayed open loop with the flow set by a model (`PrintEnv.
step_with_flow`); each model's parameters are fitted to make the replay's in-situ views hold as much material as
the recorded ones: per step, the difference of the deposit channel's mean over the view (the
material residual; the flow sets how much is laid). The shape residual, the mean absolute
difference per pixel as `replay_log` measures it, locates the mismatch but is not fitted: the
particles make it a rough function of the flow (a change of 0.3% moves where particles land,
and the deposit's outline by whole pixels).
The models are what the simulator's nominal flow leaves out:

- `flow_gain`: the flow's level is off (the dispensing pressure's calibration): one factor k;
- `pressure_lag`: the flow builds up at each run's start (the syringe's compliance and the
  ink's compressibility): k (1 - exp(-t / tau)), t the time since the run started;
- `flow_drift`: the flow wanders along the print (pressure noise, a syringe emptying): a factor
  per window of steps.

Fits are grid searches, each grid one batched replay (`vmap` over the grid), so a fit costs a
few replays and nothing is differentiated through the particle solver. The models nest
(pressure_lag and flow_drift start from the fitted gain, and keep it where they do not beat
it), so the richer one always fits at least as well; which one is named is set out at JITTER.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs import route as route_lib
from diwbench.envs.observation import PIXELS_KEY
from diwbench.envs.print_env import MAX_OFFSET_MM, STEP_MM, action_speed
from diwbench.recording.reader import PrintLog, PrintLogError

MODELS = {
    "flow_gain": "the flow's level (the dispensing pressure's calibration): a constant factor k on the nominal flow",
    "pressure_lag": "pressure build-up at each run's start (syringe compliance): flow k (1 - exp(-t / tau))",
    "flow_drift": "the flow drifting along the print (pressure noise): a factor per window of steps",
}
GRID = 12
"""Default values tried per batched replay (`grid`: fixed for a fit, so its batched replay
compiles once; fewer is faster and coarser)."""
WINDOWS = 8
"""Default number of flow_drift windows (`windows`), of at least 4 steps each."""
PARSIMONY = 0.10
JITTER = 0.005
"""Which model is named. The particles make a replay's residual a rough function of the flow: a
change of 0.3% moves where particles land and the deposit's outline by whole pixels, so the
residual of a fitted model is in part the luck of its search. Each model (and the nominal flow)
is therefore scored again as the mean residual of GRID replays of its flow jittered by JITTER
per step. Going from the nominal flow through the models by their number of parameters, a
model is named if its mean is more than PARSIMONY below the named one's and below it by more
than three standard errors of the difference; None if no model beats the nominal flow: the
mismatch is not in the flow."""


BLUR_PX = 2.0
"""The fitted residual compares the views blurred (Gaussian, this sigma in view pixels, 0.08 mm),
which damps the pixel-level chance of where particles land."""


def _blur(img):
    """Separable Gaussian blur of (..., P, P) images, sigma BLUR_PX, edges repeated."""
    r = int(3 * BLUR_PX)
    k = jnp.exp(-0.5 * (jnp.arange(-r, r + 1) / BLUR_PX) ** 2)
    k = k / k.sum()
    pad = [(0, 0)] * (img.ndim - 2)
    x = jnp.pad(img, pad + [(r, r), (0, 0)], mode="edge")
    x = sum(k[i] * x[..., i:i + img.shape[-2], :] for i in range(2 * r + 1))
    x = jnp.pad(x, pad + [(0, 0), (r, r)], mode="edge")
    return sum(k[i] * x[..., :, i:i + img.shape[-1]] for i in range(2 * r + 1))


@functools.lru_cache(maxsize=4)
def _batched_residual(env):
    """jit((B, T) factors, (2,) key, () index, (T, 2) actions, (T, P, P) recorded deposit) ->
    per step (B, T) each: the blurred views' mean |difference| (the fitted residual), the views'
    mean |difference| (as replay_log) and the mean signed difference, replay - recorded."""

    def one(factors, key, index, actions, recorded):
        state = env.reset_to(key, index)

        def body(st, xs):
            a, f, ref, ref_blur = xs
            st = env.step_with_flow(st, a, f)
            dep = jnp.round(jnp.clip(st.obs[PIXELS_KEY][..., 0], 0.0, 1.0) * 255.0) / 255.0  # as the log stores it
            d = dep - ref
            return st, (jnp.abs(_blur(dep) - ref_blur).mean(), jnp.abs(d).mean(), d.mean())

        _, out = jax.lax.scan(body, state, (actions, factors, recorded, _blur(recorded)))
        return out

    return jax.jit(jax.vmap(one, in_axes=(0, None, None, None, None)))


def run_clock(env, index: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step (T,): the time (s) since its run started, at the step's middle, and whether the
    step starts a run; from the route's kinematics and the commanded speeds (acceleration left
    out). Steps after the route's end repeat the last step's values."""
    route = route_lib.take(env.routes, int(index))
    s = route.first_s
    elapsed, starts, t_run, new_run = [], [], 0.0, True
    for a in np.asarray(actions, np.float32):
        speed = float(action_speed(jnp.asarray(a[0])))
        step = route_lib.advance_jit(route, s, STEP_MM, jnp.float32(MAX_OFFSET_MM * a[1]))
        dt = float(step.s_new - s) / max(speed, 1e-6)
        starts.append(new_run)
        elapsed.append(t_run + 0.5 * dt)
        t_run += dt
        new_run = bool(step.run_done)
        if new_run:
            t_run = 0.0
        s = step.s_next
        if bool(step.path_done):
            break
    T = len(actions)
    pad = T - len(elapsed)  # steps after the route's end (a log stops there): no new run
    return np.asarray(elapsed + [elapsed[-1]] * pad), np.asarray(starts + [False] * pad)


def explain_mismatch(log: PrintLog, *, env=None, noise_free: bool = True, grid: int = GRID,
                     windows: int = WINDOWS, on_replay: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Locate where `log` and its replay differ and fit each model of `MODELS` (module
    docstring). env: the environment to replay in (default: the log's task and overrides, with
    the flow noise off when `noise_free`). grid: values per batched replay (>= 4); windows: of
flow_drift. on_replay(done, total) reports progress. A log that its nominal replay reproduces
(no step over the replay tolerance) has nothing to explain: no model is fitted.

    Returns "located" (the nominal replay's per-step residual, the steps over the tolerance, the
    first and worst, whether the recording holds more or less material, and how much of the excess
    falls in the first steps of runs), "models" (per model: description, parameters, residual,
    per-step residual and flow factors, improvement over nominal), "best" (its name) and
    "recorded_flow" (the log's own flow factors, where known: the truth for a simulated log)."""
    from diwbench.recording.replay import VIEW_TOL, env_for_log

    if log.views is None:
        raise PrintLogError(f"{log.path}: the log has no views (/diw/view); the mismatch is measured on them")
    if int(grid) < 4 or int(windows) < 1:
        raise ValueError(f"explain_mismatch: grid must be >= 4 and windows >= 1, got {grid} and {windows}")
    n_grid = int(grid)
    if log.steps < 4:
        raise PrintLogError(f"{log.path}: {log.steps} steps are too few to fit a model (at least 4)")
    if env is None:
        env, index = env_for_log(log, "off" if noise_free else "seed")
    else:
        index = int(log.metadata.get("slice", 0))
    from diwbench.evaluation.rollout import episode_keys

    seed = log.metadata.get("seed", 0) if isinstance(log.metadata.get("seed"), int) else 0
    key = episode_keys(jax.random.PRNGKey(seed), [index])[0]
    run = _batched_residual(env)
    actions = jnp.asarray(log.action, jnp.float32)
    recorded = jnp.asarray(log.views[..., 0], jnp.float32) / 255.0
    T = log.steps
    total = 1 + 2 + 3 + 8 + _windows(T, windows)[0] + 1 + len(MODELS)  # fits, then each model's expected residual
    done = [0]

    def score(factors: np.ndarray, everything: bool = False):
        """(n, T) factor sequences (n <= n_grid) -> the residual (n,) (mean over steps of the
        blurred views' mean |difference|) and its per-step values (n, T); with everything, also
        the unblurred per-step |difference| and the signed difference (n, T)."""
        f = np.ones((n_grid, T), np.float32)
        f[: len(factors)] = factors
        blurred, absd, signed = jax.device_get(run(jnp.asarray(f), key, jnp.int32(index), actions, recorded))
        done[0] += 1
        if on_replay is not None:
            on_replay(done[0], total)
        n = len(factors)
        return (blurred[:n].mean(axis=1), blurred[:n]) + ((absd[:n], signed[:n]) if everything else ())

    # the nominal flow, and where it differs
    r0, per0, abs0, signed0 = score(np.ones((1, T), np.float32), everything=True)
    elapsed, starts = run_clock(env, index, log.action)
    over = abs0[0] > VIEW_TOL
    early = elapsed < 1.5  # the first 1.5 s of each run
    excess = per0[0]
    located = {
        "residual": float(r0[0]), "per_step": per0[0].tolist(), "view_diff": abs0[0].tolist(),
        "tolerance": VIEW_TOL, "steps_over_tolerance": int(over.sum()),
        "first_step_over": int(np.argmax(over)) if over.any() else None,
        "worst_step": int(np.argmax(abs0[0])),
        "recording_holds": "more material" if signed0[0].mean() < 0 else "less material",
        "material_difference": float(-signed0[0].mean()),
        "share_in_run_starts": float(excess[early].sum() / excess.sum()) if excess.sum() > 0 else None,
        "run_start_share_of_steps": float(early.mean()), "runs": int(starts.sum()),
    }
    models: dict[str, dict[str, Any]] = {}
    result = {"steps": T, "slice": index, "noise_free": noise_free, "located": located, "models": models,
              "best": None, "parsimony": PARSIMONY, "jitter": JITTER, "grid": n_grid,
              "recorded_flow": log.flow_factor.tolist() if np.isfinite(log.flow_factor).any() else None}
    if not over.any():  # the nominal replay reproduces the recording: nothing to explain
        result["replays"] = done[0]
        return result

    def keep(name, params, factors, res, per):
        models[name] = {"description": MODELS[name], "params": params, "residual": float(res),
                        "improvement": float(1.0 - res / r0[0]) if r0[0] > 0 else 0.0,
                        "per_step": per.tolist(), "flow_factor": np.asarray(factors, np.float64).tolist(),
                        "n_params": len(params)}

    # flow_gain: a coarse grid, then a fine one around its best
    k = _refine(lambda ks: score(np.repeat(ks[:, None], T, axis=1).astype(np.float32)),
                np.linspace(0.4, 1.8, n_grid), lo=0.05, hi=3.0, base=(1.0, r0[0], per0[0]))
    gain_factors = np.full(T, k[0], np.float32)
    keep("flow_gain", {"k": float(k[0])}, gain_factors, k[1], k[2])
    # pressure_lag: a coarse grid over (k, tau) around the gain (k and tau trade off, so they are
    # searched together), then coordinate rounds: k given tau, tau given k
    taus = np.geomspace(0.03, 10.0, n_grid)
    best = (0.0, k[0], k[1], k[2])  # (tau, k, residual, per-step); tau 0: no lag, the gain alone
    for kk in k[0] * np.array([0.85, 1.0, 1.2]):
        res, per = score((kk * (1.0 - np.exp(-elapsed[None, :] / taus[:, None]))).astype(np.float32))
        i = int(np.argmin(res))
        if res[i] < best[2]:
            best = (float(taus[i]), float(kk), float(res[i]), per[i])
    tau = (best[0], best[2], best[3])
    k_lag = (best[1], best[2], best[3])
    for _ in range(2 if tau[0] > 0 else 0):
        shape = 1.0 - np.exp(-elapsed / tau[0])
        k_lag = _refine(lambda ks: score((ks[:, None] * shape[None, :]).astype(np.float32)),
                        np.linspace(k_lag[0] * 0.8, k_lag[0] * 1.25, n_grid), lo=0.05, hi=3.0, base=(k_lag[0], tau[1], tau[2]))
        lag = lambda ts: score((k_lag[0] * (1.0 - np.exp(-elapsed[None, :] / ts[:, None]))).astype(np.float32))  # noqa: E731
        tau = _refine(lag, np.geomspace(tau[0] / 2.0, tau[0] * 2.0, n_grid), lo=1e-3, hi=100.0, geometric=True,
                      base=(tau[0], k_lag[1], k_lag[2]))
    keep("pressure_lag", {"k": float(k_lag[0]), "tau_s": float(tau[0])},
         k_lag[0] * (1.0 - np.exp(-elapsed / max(tau[0], 1e-9))), tau[1], tau[2])
    # flow_drift: window by window, each window's factor (and the later ones') from a grid around the gain
    n_win, size = _windows(T, windows)
    drift = gain_factors.copy()
    best_res, best_per = k[1], k[2]
    for j in range(n_win):
        lo_i = j * size
        cand = np.repeat(drift[None, :], n_grid, axis=0)
        cand[1:, lo_i:] = (k[0] * np.linspace(0.55, 1.45, n_grid - 1))[:, None]  # row 0: as it is
        res, per = score(cand)
        i = int(np.argmin(res))
        if res[i] < best_res:
            drift, best_res, best_per = cand[i], res[i], per[i]
    keep("flow_drift", {"window_steps": size, "factors": [float(drift[min(j * size, T - 1)]) for j in range(n_win)]},
         drift, best_res, best_per)

    # which model to name: the replays' chance, measured, decides (see JITTER)
    rng = np.random.default_rng(0)

    def expected(factors) -> tuple[float, float]:
        """Mean and standard error of the residual over n_grid replays of `factors`, each jittered
        by JITTER per step: the model's residual with the particles' chance averaged out."""
        jitter = 1.0 + JITTER * rng.standard_normal((n_grid, T))
        res = score((np.asarray(factors)[None, :] * jitter).astype(np.float32))[0]
        return float(res.mean()), float(res.std(ddof=1) / np.sqrt(n_grid))

    chosen = None
    e_cur, se_cur = expected(np.ones(T))
    located["expected_residual"] = e_cur
    for name in sorted(models, key=lambda n: models[n]["n_params"]):
        m = models[name]
        e, se = expected(m["flow_factor"])
        m["expected_residual"], m["expected_se"] = e, se
        if e < (1.0 - PARSIMONY) * e_cur and e_cur - e > 3.0 * np.hypot(se, se_cur):
            chosen, e_cur, se_cur = name, e, se
    result.update(best=chosen, replays=done[0])
    return result


def _windows(T: int, windows: int) -> tuple[int, int]:
    """(number of windows, steps per window) of flow_drift: `windows` windows, of at least 4 steps."""
    size = max(4, int(np.ceil(T / windows)))
    return int(np.ceil(T / size)), size


def _refine(score, grid: np.ndarray, *, lo: float, hi: float, geometric: bool = False, base=None):
    """Best value of a 1-D grid search and a second, finer grid around it: (value, residual,
    per-step); `base` (value, residual, per-step), already scored, wins unless beaten."""
    n = len(grid)
    res, per = score(grid)
    i = int(np.argmin(res))
    if geometric:
        ratio = grid[1] / grid[0]
        fine = np.geomspace(grid[i] / ratio, grid[i] * ratio, n)
    else:
        step = grid[1] - grid[0]
        fine = np.linspace(grid[i] - step, grid[i] + step, n)
    fine = np.clip(fine, lo, hi)
    res2, per2 = score(fine)
    j = int(np.argmin(res2))
    found = (float(fine[j]), float(res2[j]), per2[j]) if res2[j] <= res[i] else (float(grid[i]), float(res[i]), per[i])
    if base is not None and base[1] <= found[1]:
        return float(base[0]), float(base[1]), np.asarray(base[2])
    return found


def mismatch_summary(out: dict[str, Any]) -> dict[str, Any]:
    """`explain_mismatch`'s result without per-step lists, JSON-ready."""
    loc = {k: v for k, v in out["located"].items() if k != "per_step"}
    models = {n: {k: v for k, v in m.items() if k not in ("per_step", "flow_factor")} for n, m in out["models"].items()}
    return {**{k: v for k, v in out.items() if k not in ("located", "models", "recorded_flow")},
            "located": loc, "models": models}
