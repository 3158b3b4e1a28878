"""Batched replays of a set of recordings under sets of effects, compared with the recorded views.

    rp = Replayer(env, recs)
    out = rp.run([Column(0, {}), Column(0, {"flow_gain": 1.2})])   # the nominal and a gain
    out[1].blocks            # (T, 14, 14) recorded minus replayed deposit, block means

Each column replays one recording's actions open loop (`PrintEnv.step_with_effects`) under one
set of effect parameters, optionally with the particles' chance redrawn (`chance` > 0: the
emitter's random draws from another key and the flow jittered by JITTER per step). Columns
run `batch` at a time through one compiled, vmapped replay, which is compiled once per env,
length and batch size and reused by every fit of a report (and by every report of a process).

Per column and step it returns the deposit channel's difference (recorded minus replayed, as
the log stores it: rounded to 1/255) as means over BLOCK_PX x BLOCK_PX pixel blocks (the fit's
residual: block means average out where single particles land), over the view (the material
difference) and its mean absolute value (as `diwbench replay`); the replay's clock, nozzle
position and view heading; and, kept on the device until asked for, the replayed views and the
deposit around the nozzle (for re-rendering the view under camera effects,
`diwbench.mismatch.render`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from diwbench.envs import route as route_lib
from diwbench.envs.effects import Effects
from diwbench.envs.observation import PIXELS_KEY, VIEW_MM, VIEW_PIXELS

BLOCK_PX = 6
"""Side of the blocks (view pixels, 0.25 mm) over which the residual is averaged."""
N_BLOCKS = VIEW_PIXELS // BLOCK_PX
JITTER = 0.005
"""Flow jitter per step (a fraction) of a replay whose chance is redrawn."""
CAMERA_MARGIN_MM = 0.6
"""How far the deposit kept around the nozzle reaches beyond the view (the largest camera offset
a re-rendering may ask for)."""


@dataclasses.dataclass(frozen=True)
class Column:
    """One replay: recording `rec`, effect parameters `effects` ({name: value}; others off) and
    `chance` (0: the recording's own episode key; k > 0: the k-th redraw of the particles'
    chance)."""

    rec: int
    effects: tuple = ()
    chance: int = 0

    @staticmethod
    def of(rec: int, effects: dict[str, float] | None = None, chance: int = 0) -> "Column":
        return Column(int(rec), tuple(sorted((effects or {}).items())), int(chance))

    @property
    def values(self) -> dict[str, float]:
        return dict(self.effects)


@dataclasses.dataclass
class ColumnResult:
    """A column's replay (T steps of its recording; see the module docstring): blocks
    (T, N_BLOCKS, N_BLOCKS), material (T,), absdiff (T,), time_s (T,), nozzle_mm (T, 3),
    heading (T,) rad, run_start_s (T,), done (T,) bool; `views()` (T, 84, 84) and `crops()`
    ((T, W, W) mm, origins (T, 2) cells) fetch the rest from the device."""

    column: Column
    blocks: np.ndarray
    material: np.ndarray
    absdiff: np.ndarray
    time_s: np.ndarray
    nozzle_mm: np.ndarray
    heading: np.ndarray
    run_start_s: np.ndarray
    done: np.ndarray
    _device: Any = None
    _slot: int = 0

    def views(self) -> np.ndarray:
        T = self.blocks.shape[0]
        return np.asarray(self._device["views"][self._slot, :T])

    def crops(self) -> tuple[np.ndarray, np.ndarray]:
        T = self.blocks.shape[0]
        return np.asarray(self._device["crops"][self._slot, :T]), np.asarray(self._device["origin"][self._slot, :T])


def default_batch() -> int:
    """Columns per compiled replay: 8 on a CPU (its cost grows with the batch), 32 on an accelerator."""
    return 8 if jax.default_backend() == "cpu" else 32


def crop_cells(env) -> int:
    """Side (cells) of the deposit kept around the nozzle: the view's diagonal and the camera margin."""
    cfg = env.sim.config
    need = (math.sqrt(2.0) * VIEW_MM + 2.0 * CAMERA_MARGIN_MM) / cfg.cell_mm + 4
    return int(min(cfg.bed_cells, 8 * math.ceil(need / 8)))


@functools.lru_cache(maxsize=8)
def _compiled(env, n_steps: int, batch: int):
    """jit(vmap(one column)) for `env`, `n_steps` steps, `batch` columns (cached)."""
    cfg = env.sim.config
    W = crop_cells(env)
    n = cfg.bed_cells

    def one(fx, key, chance_key, jitter, index, actions, recorded):
        state = env.reset_to(key, index)
        route = route_lib.take(env.routes, index)
        factors = 1.0 + jitter * jax.random.normal(chance_key, (n_steps,))

        def body(st, xs):
            a, f, ref = xs
            st = env.step_with_effects(st, a, fx, f)
            ps = st.pipeline_state
            view = jnp.round(jnp.clip(st.obs[PIXELS_KEY][..., 0], 0.0, 1.0) * 255.0) / 255.0  # as the log stores it
            d = ref - view
            blocks = d.reshape(N_BLOCKS, BLOCK_PX, N_BLOCKS, BLOCK_PX).mean(axis=(1, 3))
            deposit = env.sim.deposit(ps.sim)
            origin = jnp.clip(jnp.floor(ps.sim.nozzle_pos[:2] / cfg.cell_mm).astype(jnp.int32) - W // 2, 0, n - W)
            crop = jax.lax.dynamic_slice(deposit, (origin[1], origin[0]), (W, W))
            out = {"blocks": blocks, "material": d.mean(), "absdiff": jnp.abs(d).mean(), "time_s": ps.sim.time,
                   "nozzle_mm": ps.sim.nozzle_pos, "heading": route_lib.heading_at(route, ps.s),
                   "run_start_s": ps.run_start_s, "done": st.done > 0.5, "views": view, "crops": crop,
                   "origin": origin}
            return st, out

        _, out = jax.lax.scan(body, state, (actions, factors, recorded))
        return out

    def run(fx, keys, chance_keys, jitters, indices, actions, rec_ids, recorded_all):
        recorded = recorded_all[rec_ids]
        return jax.vmap(one)(fx, keys, chance_keys, jitters, indices, actions[rec_ids], recorded)

    return jax.jit(run)


class Replayer:
    """Batched replays of recordings `recs` in `env` (see the module docstring). batch: columns
    per compiled call (default `default_batch()`). base: effect parameters every column starts
    from (a printer's reference, `diwbench.mismatch.reference`), a column's own values replacing
    them. Results are cached by column, so a column asked for twice is replayed once; `replays`
    counts the columns replayed."""

    def __init__(self, env, recs, batch: int | None = None, base: dict[str, float] | None = None):
        self.env, self.recs = env, recs
        self.base = dict(base or {})
        self.batch = int(batch or default_batch())
        T = max(r.T for r in recs)
        self.n_steps = 8 * math.ceil(T / 8)  # a few lengths only, so the compiled replay is reused
        actions = np.zeros((len(recs), self.n_steps, 2), np.float32)
        recorded = np.zeros((len(recs), self.n_steps, VIEW_PIXELS, VIEW_PIXELS), np.float32)
        for i, r in enumerate(recs):
            actions[i, : r.T] = r.actions
            actions[i, r.T:] = r.actions[-1]
            recorded[i, : r.T] = r.views
        self._actions = jnp.asarray(actions)
        self._recorded = jnp.asarray(recorded)
        self._keys = np.stack([r.key for r in recs]).astype(np.uint32)
        self._indices = np.asarray([r.index for r in recs], np.int32)
        self._fn = _compiled(env, self.n_steps, self.batch)
        self._cache: dict[Column, ColumnResult] = {}
        self.replays = 0
        self.calls = 0

    def run(self, columns: list[Column], on_call=None) -> list[ColumnResult]:
        """The results of `columns`, in order; on_call(columns replayed so far) after each
        compiled call (progress)."""
        todo = list(dict.fromkeys(c for c in columns if c not in self._cache))
        for start in range(0, len(todo), self.batch):
            part = todo[start: start + self.batch]
            padded = part + [part[-1]] * (self.batch - len(part))
            fx = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[Effects.from_values({**self.base, **c.values})
                                                                      for c in padded])
            keys = jnp.asarray(self._keys[[c.rec for c in padded]])
            chance = jnp.stack([jax.random.fold_in(jnp.asarray(self._keys[c.rec]), 7919 + c.chance) for c in padded])
            keys = jnp.where(jnp.asarray([c.chance > 0 for c in padded])[:, None], chance, keys)
            jitters = jnp.asarray([JITTER if c.chance > 0 else 0.0 for c in padded], jnp.float32)
            rec_ids = jnp.asarray([c.rec for c in padded], jnp.int32)
            dev = self._fn(fx, keys, chance, jitters, jnp.asarray(self._indices[[c.rec for c in padded]]),
                           self._actions, rec_ids, self._recorded)
            small = jax.device_get({k: v for k, v in dev.items() if k not in ("views", "crops", "origin")})
            for slot, c in enumerate(part):
                T = self.recs[c.rec].T
                self._cache[c] = ColumnResult(
                    column=c, blocks=small["blocks"][slot, :T], material=small["material"][slot, :T],
                    absdiff=small["absdiff"][slot, :T], time_s=small["time_s"][slot, :T],
                    nozzle_mm=small["nozzle_mm"][slot, :T], heading=small["heading"][slot, :T],
                    run_start_s=small["run_start_s"][slot, :T], done=small["done"][slot, :T],
                    _device=dev, _slot=slot)
            self.replays += len(part)
            self.calls += 1
            if on_call is not None:
                on_call(self.replays)
        return [self._cache[c] for c in columns]

    def describe(self) -> dict[str, Any]:
        return {"batch": self.batch, "steps": self.n_steps, "replays": self.replays, "compiled_calls": self.calls,
                "base": dict(self.base),
                "env": json.loads(json.dumps(self.env.describe(), default=str))}
