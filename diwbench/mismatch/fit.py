"""Fitting a model (one or two effects of the library) to a set of recordings by least squares on
the residual: the recorded minus the replayed deposit, in block means per view and step.

Two fitted halves: the steps fall in windows of `window` steps, alternately in fold A and B;
each model is fitted on A and, separately, on B, and scored on the fold it did not see, so every
step is held out once (`diwbench.mismatch.choose` names a model on the held-out residual).

- Physics effects (the flow, the ink, the machine) change the deposit, so each evaluation is a
  replay of the print. The particle solver gives no useful derivative (particles leave the
  nozzle whole, so the deposit is a step function of the flow), so the fit is Gauss-Newton on
  finite differences: one probe replay per parameter gives the first Jacobian, each step is a
  bound-constrained linear least-squares solve (`scipy.optimize.lsq_linear`), and each new
  replay updates the Jacobian by the secant (Broyden) rule. A step that does not lower the
  fold's residual is halved. The iteration is our own rather than `mujoco.minimize`'s because
  every model's trial points of a round go into one batched replay (the replays are the cost),
  where `least_squares` evaluates its line-search points one at a time.
- Camera effects (offset, gain and bias) leave the deposit as it is: they are fitted on the
  replay's deposit re-rendered through the camera (`diwbench.mismatch.render`), by
  `mujoco.minimize.least_squares` with the render's Jacobian (`jax.jacfwd`), no replay needed.

Each parameter gets a 95% interval from the final Jacobian J: the sandwich covariance
(J'J)^-1 (sum over windows of J_w' r_w r_w' J_w) (J'J)^-1, which allows for the residuals of one
window being correlated, plus the fit's response to the particles' own chance (the Gauss-Newton
step that the difference between jittered replays of the nominal print would cause); the
candidate's entry (`diwbench.mismatch.explain`) adds the two halves' disagreement and how far one
more Gauss-Newton step would still move the fit.
"""

from __future__ import annotations

import dataclasses
import io
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import lsq_linear

from diwbench.mismatch.library import LIBRARY, values_of
from diwbench.mismatch.replay import Column, ColumnResult

WINDOW = 4
"""Steps per held-out window (the view shows about 5 steps of bead: shorter windows would share
most of what they see with their neighbours)."""
ITERATIONS = 3
"""Gauss-Newton rounds of a physics fit after its first (probe) step."""


@dataclasses.dataclass
class Rows:
    """The residual's rows: every block of every step of every recording, flattened (M,), with
    each row's recording, step, window and fold (0: A, 1: B)."""

    steps: list[int]
    rec: np.ndarray
    step: np.ndarray
    window: np.ndarray
    fold: np.ndarray
    per_step: int

    @classmethod
    def of(cls, recs, per_step: int, window: int = WINDOW) -> "Rows":
        rec, step, win, fold = [], [], [], []
        offset = 0
        for i, r in enumerate(recs):
            s = np.repeat(np.arange(r.T), per_step)
            w = s // window
            rec.append(np.full(s.shape, i))
            step.append(s)
            win.append(w + offset)
            fold.append(w % 2)
            offset += int(w.max()) + 1
        return cls([r.T for r in recs], *(np.concatenate(a) for a in (rec, step, win, fold)), per_step)

    @property
    def M(self) -> int:
        return int(self.rec.shape[0])

    def vector(self, results: list[ColumnResult]) -> np.ndarray:
        """The residual (M,) of one model's columns, one per recording, in order."""
        return np.concatenate([np.asarray(r.blocks, np.float64).reshape(-1) for r in results])

    def train(self, fold: int) -> np.ndarray:
        return self.fold == fold

    def sse(self, r: np.ndarray, mask: np.ndarray) -> float:
        return float(np.sum(r[mask] ** 2))


@dataclasses.dataclass
class Model:
    """A model to fit: effects of the library, their parameters concatenated (`theta`). base:
    the replays' starting effect parameters (a printer's reference): a parameter in it starts
    there instead of off, and probes as far from it as `Effect.probe` is from off."""

    names: tuple[str, ...]
    base: dict = dataclasses.field(default_factory=dict)

    @property
    def params(self) -> list[str]:
        return [p for n in self.names for p in LIBRARY[n].params]

    @property
    def n_params(self) -> int:
        return len(self.params)

    @property
    def label(self) -> str:
        return " + ".join(self.names)

    @property
    def rendered(self) -> bool:
        return all(LIBRARY[n].rendered for n in self.names)

    def _spec(self, key):
        return [v for n in self.names for v in getattr(LIBRARY[n], key)]

    @property
    def off(self) -> np.ndarray:
        """Where the fit starts: the base's value of each parameter, else the effect's off."""
        return np.asarray([self.base.get(p, v) for p, v in zip(self.params, self._spec("off"))], np.float64)

    @property
    def log(self) -> np.ndarray:
        return np.asarray([LIBRARY[n].is_log(i) for n in self.names for i in range(LIBRARY[n].n_params)])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        b = np.asarray(self._spec("bounds"), np.float64)
        return b[:, 0], b[:, 1]

    @property
    def probe(self) -> np.ndarray:
        """The first finite-difference point: `Effect.probe`, moved with the start where the base
        holds the parameter (the same step in the fitted coordinates), kept within the bounds."""
        lib_off = np.asarray(self._spec("off"), np.float64)
        probe = np.asarray(self._spec("probe"), np.float64)
        if not any(p in self.base for p in self.params):
            return probe
        u0, step = self.to_u(self.off), self.to_u(probe) - self.to_u(lib_off)
        moved = self.to_theta(u0 + step)
        lo, hi = self.bounds
        return np.where((moved > hi) | (moved < lo), self.to_theta(u0 - step), moved)

    # fitted coordinates u: the parameter, or its logarithm (`Effect.log`)
    def to_u(self, theta) -> np.ndarray:
        theta = np.asarray(theta, np.float64)
        return np.where(self.log, np.log(np.maximum(theta, 1e-12)), theta)

    def to_theta(self, u) -> np.ndarray:
        u = np.asarray(u, np.float64)
        return np.where(self.log, np.exp(u), u)

    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.bounds
        return self.to_u(lo), self.to_u(hi)

    def values(self, theta) -> dict[str, float]:
        return values_of(self.names, theta)


@dataclasses.dataclass
class FoldFit:
    """A model fitted on one fold: theta, its residual r (M,) over every row (from its replay or
    render), the training residual's sum of squares, the Jacobian J (M, p) in the fitted
    coordinates, and the replays it took."""

    theta: np.ndarray
    r: np.ndarray
    sse_train: float
    J: np.ndarray
    results: list | None = None
    history: list = dataclasses.field(default_factory=list)
    resolution: np.ndarray | None = None
    """|theta change| (p,) that one more Gauss-Newton step would make: how far from converged."""


def _ls_step(J, r, u, lo, hi, mask) -> np.ndarray:
    """The Gauss-Newton step from u: argmin |r + J du| over the rows in mask, u + du in [lo, hi]."""
    A = J[mask]
    if not np.any(A):
        return np.zeros_like(u)
    # scale columns (parameters of very different sizes) so the solve is well conditioned
    s = np.maximum(np.linalg.norm(A, axis=0), 1e-12)
    res = lsq_linear(A / s, -r[mask], bounds=((lo - u) * s - 1e-12, (hi - u) * s + 1e-12), method="bvls")
    return res.x / s


def _broyden(J, s, dr):
    """Secant update of J (M, p) by the step s (p,) and the change dr (M,) of the residual."""
    ss = float(s @ s)
    if ss < 1e-18:
        return J
    return J + np.outer(dr - J @ s, s) / ss


class PhysicsFitter:
    """Fits physics models through batched replays (module docstring): `run_columns` replays a
    list of columns (batched, cached); `base` holds the nominal replay's column results, one per
    recording. Every round's trial points of every model and fold go into one call."""

    def __init__(self, rows: Rows, run_columns: Callable[[list[Column]], list[ColumnResult]], n_recs: int,
                 base: list[ColumnResult]):
        self.rows, self.run_columns, self.n_recs = rows, run_columns, n_recs
        self.base = base
        self.r0 = rows.vector(base)

    def evaluate(self, entries: list[dict[str, float]]) -> list[list[ColumnResult]]:
        """Per entry ({effect parameter: value}), its column results, one per recording."""
        cols = [Column.of(i, v) for v in entries for i in range(self.n_recs)]
        out = self.run_columns(cols)
        n = self.n_recs
        return [out[i * n:(i + 1) * n] for i in range(len(entries))]

    def probe_jacobians(self, models: list[Model]) -> dict[str, np.ndarray]:
        """{model label: J (M, p)}: finite differences from off to each parameter's probe value
        (`Effect.probe`), one replay per parameter."""
        entries, keys = [], []
        for m in models:
            for k in range(m.n_params):
                u = m.to_u(m.off)
                du = m.to_u(m.probe)[k] - u[k]
                u[k] += du
                entries.append(m.values(m.to_theta(u)))
                keys.append((m.label, k, du))
        results = self.evaluate(entries)
        cols: dict[str, dict[int, np.ndarray]] = {}
        for (label, k, du), res in zip(keys, results):
            cols.setdefault(label, {})[k] = (self.rows.vector(res) - self.r0) / du
        return {label: np.stack([c[k] for k in sorted(c)], axis=1) for label, c in cols.items()}

    def fit(self, starts: dict[tuple[str, int], tuple[Model, np.ndarray, np.ndarray]], *,
            iterations: int = ITERATIONS, extra: dict[str, dict[str, float]] | None = None,
            on_round: Callable[[int], None] | None = None) -> dict[str, list[FoldFit]]:
        """Fit each (model label, fold) of `starts` -> (model, starting theta, starting Jacobian
        (M, p) in the fitted coordinates) on that fold's rows: {label: [fit on A, fit on B]}.
        extra: per label, effect values held fixed in its replays (a camera fitted apart)."""
        rows, extra = self.rows, extra or {}
        state = {}
        for key, (m, theta0, J) in starts.items():
            state[key] = {"model": m, "mask": rows.train(key[1]), "J": np.array(J, np.float64), "done": False,
                          "step": None, "accepted": True, "u0": m.to_u(theta0)}

        def values(key, u):
            m = state[key]["model"]
            return {**extra.get(m.label, {}), **m.values(m.to_theta(u))}

        # the starting points' residuals: the nominal's where a model starts off, else replayed
        todo = [k for k, s in state.items() if np.any(s["model"].to_theta(s["u0"]) != s["model"].off)
                or extra.get(k[0])]
        res = self.evaluate([values(k, state[k]["u0"]) for k in todo])
        start_res = dict(zip(todo, res))
        for key, s in state.items():
            rr = start_res.get(key, self.base)
            r = rows.vector(rr)
            s["best"] = (s["u0"].copy(), r, rows.sse(r, s["mask"]), rr)
            s["history"] = [(s["model"].to_theta(s["u0"]).tolist(), s["best"][2])]
        for it in range(iterations + 1):
            trial = {}
            for key, s in state.items():
                if s["done"]:
                    continue
                m = s["model"]
                lo, hi = m.u_bounds()
                u_best, r_best = s["best"][0], s["best"][1]
                du = _ls_step(s["J"], r_best, u_best, lo, hi, s["mask"]) if s["accepted"] else 0.5 * s["step"]
                s["pending"] = np.abs(m.to_theta(np.clip(u_best + du, lo, hi)) - m.to_theta(u_best))
                scale = np.abs(m.to_u(m.probe) - m.to_u(m.off)) + 1e-9
                if np.all(np.abs(du) < 0.02 * scale):
                    s["done"] = True
                    continue
                s["step"] = du
                # on a grid of 1% of the probe's size, so that the two halves' trial points, where
                # they agree that closely, are one replay (the replays are cached by their values)
                u_new = np.clip(u_best + du, lo, hi)
                trial[key] = np.clip(np.round(u_new / (0.01 * scale)) * (0.01 * scale), lo, hi)
            if not trial:
                break
            keys = list(trial)
            results = self.evaluate([values(k, trial[k]) for k in keys])
            for k, rr in zip(keys, results):
                s = state[k]
                r = rows.vector(rr)
                s["J"] = _broyden(s["J"], trial[k] - s["best"][0], r - s["best"][1])
                sse = rows.sse(r, s["mask"])
                s["accepted"] = sse < s["best"][2]
                if s["accepted"]:
                    s["best"] = (trial[k], r, sse, rr)
                s["history"].append((s["model"].to_theta(trial[k]).tolist(), sse))
            if on_round is not None:
                on_round(it)
        for s in state.values():  # how far one more step would go
            if not s["done"]:
                m = s["model"]
                lo, hi = m.u_bounds()
                u_best = s["best"][0]
                du = _ls_step(s["J"], s["best"][1], u_best, lo, hi, s["mask"])
                s["pending"] = np.abs(m.to_theta(np.clip(u_best + du, lo, hi)) - m.to_theta(u_best))
        out: dict[str, list] = {}
        for (label, f), s in sorted(state.items(), key=lambda kv: kv[0][1]):
            u, r, sse, rr = s["best"]
            out.setdefault(label, [None, None])[f] = FoldFit(theta=s["model"].to_theta(u), r=r, sse_train=sse,
                                                             J=s["J"], results=rr, history=s["history"],
                                                             resolution=s.get("pending"))
        return out


class CameraFitter:
    """Fits camera models on re-renderings of base replays (module docstring): one base column
    result per recording (the nominal, or a physics model's replay)."""

    def __init__(self, env, rows: Rows, recs, base: list[ColumnResult]):
        from diwbench.mismatch.render import render_fn

        self.env, self.rows, self.recs = env, rows, recs
        self.exact, self.smooth = render_fn(env, False), render_fn(env, True)
        self.inputs = []
        for res in base:
            crops, origin = res.crops()
            self.inputs.append((jnp.asarray(crops), jnp.asarray(origin), jnp.asarray(res.nozzle_mm[:, :2], jnp.float32),
                                jnp.asarray(res.heading, jnp.float32)))
        self.recorded = [jnp.asarray(r.views) for r in recs]

    @staticmethod
    def camera_vector(values: dict[str, float]) -> np.ndarray:
        return np.asarray([values.get("camera_offset_x_mm", 0.0), values.get("camera_offset_y_mm", 0.0),
                           values.get("camera_gain", 1.0), values.get("camera_bias", 0.0)], np.float64)

    def _blocks(self, views, rec):
        from diwbench.mismatch.replay import BLOCK_PX, N_BLOCKS

        d = rec - views
        T = d.shape[0]
        return d.reshape(T, N_BLOCKS, BLOCK_PX, N_BLOCKS, BLOCK_PX).mean(axis=(2, 4)).reshape(-1)

    def residual(self, camera: np.ndarray) -> np.ndarray:
        """The residual (M,) with the base replays seen through `camera` (4,)."""
        cam = jnp.asarray(camera, jnp.float32)
        out = [self._blocks(self.exact(*inp, cam), rec) for inp, rec in zip(self.inputs, self.recorded)]
        return np.asarray(jnp.concatenate(out), np.float64)

    def _jacobian(self, camera: np.ndarray) -> np.ndarray:
        cam = jnp.asarray(camera, jnp.float32)

        def r(c):
            return jnp.concatenate([self._blocks(self.smooth(*inp, c), rec) for inp, rec in zip(self.inputs, self.recorded)])

        return np.asarray(jax.jacfwd(r)(cam), np.float64)  # (M, 4)

    def fit(self, model: Model, fixed: dict[str, float] | None = None, x0: np.ndarray | None = None) -> list[FoldFit]:
        """Fit the camera parameters of `model` on fold A and on fold B (others at `fixed`)."""
        from mujoco import minimize

        idx = [["camera_offset_x_mm", "camera_offset_y_mm", "camera_gain", "camera_bias"].index(p) for p in model.params]
        base = self.camera_vector(fixed or {})
        lo, hi = model.bounds
        fits = []
        for f in (0, 1):
            mask = self.rows.train(f)

            def full(x):
                c = base.copy()
                c[idx] = x
                return c

            def residual(x):
                x = np.asarray(x, np.float64).reshape(len(idx), -1)
                return np.stack([self.residual(full(x[:, k]))[mask] for k in range(x.shape[1])], axis=1)

            def jacobian(x, r):
                return self._jacobian(full(np.asarray(x, np.float64).ravel()))[mask][:, idx]

            start = model.off.copy() if x0 is None else np.asarray(x0, np.float64)
            for k in range(len(idx)):
                if start[k] == model.off[k]:
                    start[k] = np.clip(start[k], lo[k] + 1e-6, hi[k] - 1e-6)
            x, _ = minimize.least_squares(start, residual, bounds=(lo, hi), jacobian=jacobian, max_iter=30,
                                          verbose=0, output=io.StringIO(), x_scale="jac")
            x = np.asarray(x, np.float64).ravel()
            r = self.residual(full(x))
            J = self._jacobian(full(x))[:, idx]
            fits.append(FoldFit(theta=x, r=r, sse_train=self.rows.sse(r, mask), J=J))
        return fits


def interval(model: Model, theta: np.ndarray, J: np.ndarray, r: np.ndarray, rows: Rows,
             chance: list[np.ndarray]) -> np.ndarray:
    """95% half-widths (p,) of theta (module docstring). J (M, p) in the fitted coordinates,
    r (M,) the residual at theta, chance: residual differences (M,) between jittered replays of
    the nominal print and its replay. Where the residual stays above the chance floor (the
    simulator is not the printer), the chance term is scaled by their ratio, as a least-squares
    covariance is by the reduced chi-square."""
    p = model.n_params
    if p == 0:
        return np.zeros(0)
    JtJ = J.T @ J
    try:
        inv = np.linalg.inv(JtJ + 1e-12 * np.trace(JtJ) * np.eye(p))
    except np.linalg.LinAlgError:
        return np.full(p, np.inf)
    meat = np.zeros((p, p))
    for w in np.unique(rows.window):
        sel = rows.window == w
        g = J[sel].T @ r[sel]
        meat += np.outer(g, g)
    cov = inv @ meat @ inv
    if chance:
        # a difference of two replays holds two draws of the chance: half its variance is one's
        shifts = np.stack([inv @ (J.T @ e) for e in chance])
        floor = float(np.mean([np.mean(e ** 2) for e in chance]))
        misfit = max(1.0, float(np.mean(r ** 2)) / max(floor, 1e-30))
        cov = cov + misfit * 0.5 * (shifts.T @ shifts) / len(chance)
    sd_u = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # back to the parameter: d theta = theta du for a logarithmic coordinate
    sd = np.where(model.log, np.asarray(theta) * sd_u, sd_u)
    return 1.96 * sd
