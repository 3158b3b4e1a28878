"""The deposition simulator: `Simulator(config)` with pure `init`, `substep`, `move` and `dwell`.

One substep:
  1. bake settled (or old) particles into the heightfield;
  2. spread the heightfield (thin-film law of the material); the nozzle plows it aside;
  3. emit new particles at the nozzle tip;
  4. the MJX step (`diwbench.sim.mjx_step`): gravity and the ink's drag move the particles (and the mocap nozzle);
  5. neighbour grid, PBF density projection with plate/deposit/nozzle constraints, Coulomb
     friction on the plate and deposit;
  6. velocities from the position change.
Every function is pure, jit- and vmap-able; vmap over states (and commands) for a batch.

Substeps under vmap: every move takes `config.substeps` substeps and each env's dt is its own
move's duration / substeps (moves of 0.315 mm last 0.16 s to 1.6 s). The gantry's position
within a move is closed-form, so the nozzle path is exact for any dt; docs/architecture.md and
tests/test_sim_substeps.py give the error against a fine fixed-dt reference.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from diwbench.sim import collision, emitter, gantry, neighbors, pbf
from diwbench.sim import heightfield as hf
from diwbench.sim.config import SimConfig
from diwbench.sim.mjx_step import step_fn
from diwbench.sim.nozzle import nozzle_sdf
from diwbench.sim.scene import PARK_Z_MM, build_model
from diwbench.sim.state import SimState


class Simulator:
    """A batched-by-vmap DIW deposition simulator on MuJoCo MJX.

    Args:
      config: a `SimConfig`; keyword overrides are applied with `config.replace(**overrides)`.
    """

    def __init__(self, config: SimConfig | None = None, **overrides):
        config = (config or SimConfig()).replace(**overrides) if overrides else (config or SimConfig())
        self.config = config.validate()
        self.mj_model: mujoco.MjModel = build_model(self.config)
        self.mjx_model = mjx.put_model(self.mj_model)
        self._mjx_step = step_fn(self.config.mjx_pipeline)
        self._park = jnp.array([0.5 * config.bed_size_mm, 0.5 * config.bed_size_mm, PARK_Z_MM])

    # ---- construction ------------------------------------------------------------------------
    def init(self, key: jax.Array, nozzle_pos=None) -> SimState:
        """An empty bed, all pool slots free, the nozzle at `nozzle_pos` (3,) mm (default: above
        the bed centre at print height). Built by a compiled function, so a state made here and
        one returned by a compiled step have the same placement (no second compilation)."""
        if nozzle_pos is None:
            c = 0.5 * self.config.bed_size_mm
            nozzle_pos = (c, c, self.config.print_height_mm)
        return self._init_compiled(key, jnp.asarray(nozzle_pos, jnp.float32))

    @functools.cached_property
    def _init_compiled(self):
        return jax.jit(self._init)

    def _init(self, key, nozzle_pos) -> SimState:
        cfg = self.config
        p = cfg.pool_size
        data = mjx.make_data(self.mjx_model)
        qpos = jnp.broadcast_to(self._park, (p, 3)).ravel()
        data = data.replace(qpos=qpos, mocap_pos=nozzle_pos[None, :])
        n = cfg.bed_cells
        return SimState(
            data=data, active=jnp.zeros((p,), bool), age=jnp.zeros((p,), jnp.float32),
            heightfield=jnp.zeros((n, n), jnp.float32), nozzle_pos=nozzle_pos,
            nozzle_speed=jnp.zeros((), jnp.float32), emit_carry=jnp.zeros((), jnp.float32),
            emit_slot=jnp.zeros((), jnp.int32), emitted=jnp.zeros((), jnp.int32),
            baked=jnp.zeros((), jnp.int32), neighbor_overflow=jnp.zeros((), jnp.int32),
            time=jnp.zeros((), jnp.float32), key=key,
        )

    def init_with_particles(self, key: jax.Array, positions, nozzle_pos=None) -> SimState:
        """Like `init`, with particles already at `positions` (N, 3) mm, N <= pool_size, counted
        as emitted (for tests and benchmarks)."""
        state = self.init(key, nozzle_pos)
        positions = jnp.asarray(positions, jnp.float32)
        n = positions.shape[0]
        if positions.ndim != 2 or positions.shape[1] != 3 or n > self.config.pool_size:
            raise ValueError(
                f"positions must have shape (N, 3) with N <= pool_size={self.config.pool_size}, "
                f"got {tuple(positions.shape)}"
            )
        return self._place_compiled(state, positions)

    @functools.cached_property
    def _place_compiled(self):
        def place(state, positions):
            n = positions.shape[0]
            x = state.positions.at[:n].set(positions)
            return state.replace(
                data=state.data.replace(qpos=x.ravel()),
                active=state.active.at[:n].set(True), emitted=jnp.asarray(n, jnp.int32),
            )

        return jax.jit(place)

    # ---- one substep -------------------------------------------------------------------------
    def substep(self, state: SimState, tip, flow, dt, spread=None, spread_dt=None) -> SimState:
        """Advance by dt (s) with the nozzle tip at `tip` (3,) mm and flow Q (mm^3/s).

        spread: None spreads the heightfield by dt; a bool (static, or an unbatched traced
        scalar such as a scan index test) spreads it by `spread_dt` (s; default
        `spread_interval` * dt) or not at all.
        """
        cfg = self.config
        tip = jnp.asarray(tip, jnp.float32)
        dt = jnp.asarray(dt, jnp.float32)
        key, k_emit = jax.random.split(state.key)
        x, v = state.positions, state.velocities
        active, age, h = state.active, state.age, state.heightfield

        if cfg.bake:
            h, active, n_baked = self._bake(x, v, active, age, h, tip)
        else:
            n_baked = jnp.zeros((), jnp.int32)
        if spread is None:
            h = hf.spread(h, dt, cfg)
        else:
            by = dt * cfg.spread_interval if spread_dt is None else jnp.asarray(spread_dt, jnp.float32)
            h = jax.lax.cond(spread, lambda a: hf.spread(a, by, cfg), lambda a: a, h)
        h = hf.plow(h, tip, cfg)
        x, v, active, age, carry, slot, n_emit = emitter.emit(
            k_emit, x, v, active, age, state.emit_carry, state.emit_slot, tip, flow, dt, cfg
        )
        x = jnp.where(active[:, None], x, self._park)
        v = jnp.where(active[:, None], v, 0.0)
        x_old = x

        model = self.mjx_model.tree_replace({"opt.timestep": jnp.maximum(dt, 1e-6)})
        data = state.data.replace(qpos=x.ravel(), qvel=v.ravel(), mocap_pos=tip[None, :])
        data = self._mjx_step(model, data)
        x_pred = data.qpos.reshape(-1, 3)
        x_pred = jnp.where(active[:, None], x_pred, self._park)

        cand, overflow = neighbors.grid_candidates(x_pred, active, cfg)
        cand, overflow_compact = neighbors.compact_candidates(x_pred, cand, cfg)
        overflow = jnp.maximum(overflow, overflow_compact)
        x_new = pbf.project_density(x_pred, active, cand, tip, h, cfg)
        x_new = collision.plate_friction(x_new, x_old, x_pred, h, cfg)
        x_new, _ = collision.project_all(x_new, tip, h, cfg)
        x_new = jnp.where(active[:, None], x_new, self._park)

        v_new = jnp.where(dt > 0, (x_new - x_old) / jnp.maximum(dt, 1e-6), v)
        speed = jnp.sqrt(jnp.sum(v_new * v_new, axis=1, keepdims=True) + 1e-20)
        v_new = v_new * jnp.minimum(1.0, cfg.max_speed_mm_s / speed)
        v_new = jnp.where(active[:, None], v_new, 0.0)

        data = data.replace(qpos=x_new.ravel(), qvel=v_new.ravel())
        return state.replace(
            data=data, active=active, age=jnp.where(active, age + dt, 0.0), heightfield=h,
            emit_carry=carry, emit_slot=slot, emitted=state.emitted + n_emit,
            baked=state.baked + n_baked, neighbor_overflow=jnp.maximum(state.neighbor_overflow, overflow),
            time=state.time + dt, key=key, nozzle_pos=tip,
        )

    def _bake(self, x, v, active, age, h, tip):
        """Move up to max_bake_per_substep settled particles into the heightfield, lowest and
        oldest first; particles past bake_max_age_s go regardless, and so do the oldest when the
        pool is nearly full (the emitter would otherwise have to wait)."""
        cfg = self.config
        r = cfg.particle_radius_mm
        speed = jnp.sqrt(jnp.sum(v * v, axis=1))
        sdf, _ = nozzle_sdf(x, tip, cfg.nozzle)
        floor = hf.sample(h, x[:, :2], cfg.cell_mm) + r
        resting = x[:, 2] <= floor + 0.5 * r
        settled = active & (age >= cfg.bake_min_age_s) & (speed < cfg.bake_speed_mm_s) & resting
        settled = settled & (sdf > cfg.bake_clearance_mm + r)
        n_free = jnp.sum((~active).astype(jnp.int32))
        crowded = n_free < 2 * cfg.max_emit_per_substep
        forced = active & ((age >= cfg.bake_max_age_s) | (crowded & (age >= cfg.bake_min_age_s)))
        lowness = 1.0 / (1.0 + x[:, 2])  # in (0, 1]: lower particles first
        priority = jnp.where(forced, 4.0 + age, jnp.where(settled, 2.0 + lowness, -1.0))
        k = min(cfg.max_bake_per_substep, cfg.pool_size)
        val, idx = jax.lax.top_k(priority, k)
        do = val > 0.0
        h = hf.splat(h, x[idx, :2], do.astype(jnp.float32), cfg)
        active = active.at[idx].set(active[idx] & ~do)
        return h, active, jnp.sum(do.astype(jnp.int32))

    # ---- moves -------------------------------------------------------------------------------
    def move(self, state: SimState, target, feed, exit_speed, flow, min_duration=0.0,
             travel: gantry.Travel | None = None, travel_substeps: int = 0, spread_scale=None) -> SimState:
        """Move the nozzle in a straight line to `target` (3,) mm, cruising at most at `feed`
        (mm/s), arriving at `exit_speed` (mm/s), extruding Q = `flow` (mm^3/s). The move lasts at
        least `min_duration` (s): the nozzle waits at `target` for the rest (a dwell is a
        zero-length move).

        A move always takes `config.substeps` substeps, each env its own dt, so moves of any
        duration batch. With a `travel` (a flow-less follow-up: lift, travel, wait; see
        `gantry.plan_travel`) that is active, the follow-up takes the last `travel_substeps`
        (static, < substeps) of them and the printing move the others. The heightfield spreads
        `spreads_per_move` times, at the substeps that end each equal share of the count, each
        time by the time passed since the last (times `spread_scale`, a factor that may be traced,
        where one is given: the deposit spreads as an ink of that many times lower viscosity
        would; None leaves the step as it is).
        """
        cfg = self.config
        target = jnp.asarray(target, jnp.float32)
        prof = gantry.plan_move(
            state.nozzle_pos, target, state.nozzle_speed, feed, exit_speed,
            cfg.gantry_max_speed_mm_s, cfg.gantry_max_accel_mm_s2,
        )
        k_all = cfg.substeps
        t_print = jnp.maximum(prof.duration, jnp.asarray(min_duration, jnp.float32))
        if travel is None:
            follow, k_post, t_post = jnp.zeros((), bool), 1, jnp.zeros(())
        else:
            if not 0 < travel_substeps < k_all:
                raise ValueError(f"travel_substeps must be in [1, {k_all - 1}] (< substeps), got {travel_substeps}")
            follow, k_post, t_post = travel.active, travel_substeps, travel.duration
        k_print = jnp.where(follow, k_all - k_post, k_all)
        dt_print, dt_post = t_print / k_print, t_post / k_post
        every = cfg.spread_interval

        def body(carry, i):
            st, t_spread = carry
            printing = i < k_print
            tip_print, speed = gantry.position_at(prof, (i + 1) * dt_print)
            t_now = jnp.where(printing, (i + 1) * dt_print, t_print + (i + 1 - k_print) * dt_post)
            if travel is None:
                tip = tip_print
            else:
                tip = jnp.where(printing, tip_print, gantry.travel_position(travel, (i + 1 - k_print) * dt_post))
            spread = (i + 1) % every == 0
            spread_dt = t_now - t_spread if spread_scale is None else (t_now - t_spread) * spread_scale
            st = self.substep(st, tip, jnp.where(printing, flow, 0.0), jnp.where(printing, dt_print, dt_post),
                              spread=spread, spread_dt=spread_dt)
            st = st.replace(nozzle_speed=jnp.where(printing, speed, 0.0))
            return (st, jnp.where(spread, t_now, t_spread)), None

        (state, _), _ = jax.lax.scan(body, (state, jnp.zeros((), jnp.float32)), jnp.arange(k_all))
        end = target if travel is None else jnp.where(follow, travel.end, target)
        return state.replace(nozzle_pos=end, nozzle_speed=jnp.where(follow, 0.0, prof.v1))

    def dwell(self, state: SimState, duration, flow=0.0) -> SimState:
        """Hold the nozzle still for `duration` (s), extruding `flow` (mm^3/s)."""
        state = state.replace(nozzle_speed=jnp.zeros((), jnp.float32))
        return self.move(state, state.nozzle_pos, 1.0, 0.0, flow, duration)

    # ---- read-outs ---------------------------------------------------------------------------
    def deposit(self, state: SimState) -> jnp.ndarray:
        """The whole deposit as heights (n, n) mm: the heightfield plus every active particle
        splatted as if baked now."""
        x = state.positions
        return hf.splat(state.heightfield, x[:, :2], state.active.astype(jnp.float32), self.config)

    def volumes(self, state: SimState) -> dict[str, jnp.ndarray]:
        """Emitted, heightfield, active-particle and deposited (= heightfield + active) volume
        (mm^3)."""
        vp = self.config.particle_volume_mm3
        field = hf.volume(state.heightfield, self.config)
        particles = jnp.sum(state.active.astype(jnp.float32)) * vp
        return {
            "emitted_volume_mm3": state.emitted.astype(jnp.float32) * vp,
            "heightfield_volume_mm3": field,
            "particle_volume_mm3": particles,
            "deposited_volume_mm3": field + particles,
        }

    @functools.cached_property
    def jit_move(self):
        return jax.jit(self.move)

    @functools.cached_property
    def jit_dwell(self):
        return jax.jit(self.dwell)
