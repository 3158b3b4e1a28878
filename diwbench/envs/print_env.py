"""Brax environments of the paper's MDP: print one slice's outline (`OutlineEnv`) or the whole
slice with its infill (`InfillEnv`), with the deposition simulator of `diwbench.sim`.

One control step (distance-based discretisation, Piovarci et al. 2022):
  action a in [-1, 1]^2 -> nozzle speed v = 0.2 + (a0 + 1) / 2 * 1.8 mm/s and sideways offset
  o = 0.315 * a1 mm (left of the print direction); the nozzle moves straight to the point
  0.315 mm further along the planned path (arc length; corners are cut by the chord), shifted
  by o, at speed v under the gantry's acceleration limit (the trapezoid of
  `diwbench.sim.gantry`, as in `Simulator.move`), extruding the task's flow times the
  flow-noise factor of this 0.315 mm, in `substeps` simulator substeps.
  A step never runs past the end of a print run; when a run ends the same step then travels
  (lift, move, lower; no flow) to the start of the next run, in the last `travel_substeps` of
  its `substeps` substeps (the printing move gets the others).
  The step that ends the path lifts the nozzle and lets the deposit settle `final_settle_s`.
  With `effects` (diwbench.envs.effects: flow gain, pressure build-up, ooze, flow drift,
  spreading, evaporation, bed height and tilt, backlash, camera offset, gain and bias) their
  terms change the step's flow, the nozzle's executed position, the deposit or the view; with
  every effect off (the default) the step is the nominal one, unchanged.
Observation: {"pixels/view": (84, 84, 3)} in-situ view (diwbench.envs.observation); with
  `observe_action`, also {"state": (2 K,)}: the K = `action_history` actions the env executed
  last, newest first, (speed, offset) each (clipped to [-1, 1]; before the first step, the
  planned speed's action and offset 0); with `observe_bead`, "state" also holds (after the
  actions, if any) the bead read across the planned path at 12 distances behind the nozzle,
 relative to the planned bead (diwbench.envs.bead_profile). With `hide_views` (the paper's
  observation ablations), the named channels of the view read 0 everywhere.
Reward: by default (`reward="privileged"`) the change of the whole-bed score
  (diwbench.envs.reward) of the deposit (heightfield + particles still moving) divided by one
  step's bead area (w * 0.315 mm^2), so one step of perfectly placed bead earns about 1; with
  `reward="immediate"` the change of the score of the bed inside the camera's view after the
  step only; with `reward="delayed"` the episode's final score, once, at its last step
  (`diwbench.envs.reward.REWARD_FORMS`). The state's `score` is the whole-bed score in every form.
Metrics: average_offset_mm, under_mm, over_mm (diwbench.envs.metrics), height_std_um,
  progress (fraction of the route's arc length), flow_factor.

Everything is pure and jit/vmap-able with static shapes; a batch is `jax.vmap(env.step)`.
Resets draw a slice uniformly from the environment's split and a fresh flow-noise draw from
the key. `diwbench.envs.wrappers.wrap_for_training` auto-resets each finished env with a new
slice and noise draw; under Brax's own AutoResetWrapper (`brax.envs.create`, `ppo.train`
without a `wrap_env_fn`), which restarts from one cached first state, the env refreshes that
state every step so that each episode is fresh there too (`PrintEnv._fresh_brax_restart`).
"""

from __future__ import annotations

import numbers
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from diwbench import noise as flow_noise
from diwbench.data import SliceBatch, SliceConfig, load_slice_batch
from diwbench.envs import bead_profile as bead_profile_lib
from diwbench.envs import effects as effects_lib
from diwbench.envs import metrics as metrics_lib
from diwbench.envs import reward as reward_lib
from diwbench.envs import route as route_lib
from diwbench.envs.observation import (
    MASK_FRACTION,
    PIXELS_KEY,
    STATE_KEY,
    VIEW_MM,
    VIEW_PIXELS,
    check_hide_views,
    hide_channels,
    mask_bounds,
    pixels_observation,
)
from diwbench.sim import gantry
from diwbench.sim.config import SimConfig, _check_int
from diwbench.sim.materials import _check_range
from diwbench.sim.measure import WIDTH_THRESHOLD_MM
from diwbench.sim.printing import volume_flow_mm3_s
from diwbench.sim.simulator import Simulator
from diwbench.sim.state import SimState

STEP_MM = 0.315
MIN_SPEED_MM_S = 0.2
MAX_SPEED_MM_S = 2.0
MAX_OFFSET_MM = 0.315
MAX_ACTION_HISTORY = 16
"""The most executed actions an observation's "state" can hold (`action_history`)."""
BEAD_POINTS = len(bead_profile_lib.profile_distances_mm())
"""Values `observe_bead` adds to "state": the bead across the path at 12 distances behind the nozzle."""
DEPOSIT_VIEWS = ("auto", "coverage", "height")
"""Choices of the view's deposit channel (PrintEnv's `deposit_view`)."""
BRAX_FIRST_STATE, BRAX_FIRST_OBS = "first_pipeline_state", "first_obs"
"""The state.info keys of the first state that Brax's AutoResetWrapper restarts episodes from."""


@struct.dataclass
class PrintState:
    """The environment's pipeline state (one env; batch with vmap).

    sim: SimState of the deposition simulator. slice_index: int32 index into the env's slices.
    s: arc length (mm) reached along the route. offset: current sideways offset (mm).
    noise: flow-noise generator state. score: whole-bed score (mm^2) of the last deposit.
    steps: control steps taken. key: PRNG key of the episode. recent_actions: (K, 2) the K
    actions executed last, newest first, clipped to [-1, 1] (before the first step: the
    planned speed's, offset 0); K is the env's action_history. `last_action` is its first row.
    run_start_s: print time (s) at which the current print run started (the pressure build-up
    of `effects` counts from it).
    """

    sim: SimState
    slice_index: jax.Array
    s: jax.Array
    offset: jax.Array
    noise: flow_noise.FlowNoiseState
    score: jax.Array
    steps: jax.Array
    key: jax.Array
    recent_actions: jax.Array
    run_start_s: jax.Array = 0.0

    @property
    def last_action(self) -> jax.Array:
        """(..., 2) the action executed last (the first row of recent_actions)."""
        return self.recent_actions[..., 0, :]


def speed_action(speed_mm_s):
    """The speed channel's action in [-1, 1] for `speed_mm_s` (mm/s, any shape, traceable; not
    checked). The inverse of `action_speed`."""
    return 2.0 * (speed_mm_s - MIN_SPEED_MM_S) / (MAX_SPEED_MM_S - MIN_SPEED_MM_S) - 1.0


def action_speed(action0):
    """The speed (mm/s) that the speed channel's action in [-1, 1] commands (any shape, traceable):
    -1 -> 0.2 mm/s, 1 -> 2 mm/s, linear between."""
    return MIN_SPEED_MM_S + 0.5 * (action0 + 1.0) * (MAX_SPEED_MM_S - MIN_SPEED_MM_S)


def _number(name: str, value: Any, lo: float, hi: float, unit: str = "") -> float:
    """`value` as a float after the simulator's range check (ValueError naming `name`)."""
    _check_range(name, value, lo, hi, unit)
    return float(value)


def _integer(name: str, value: Any, lo: int, hi: int) -> int:
    _check_int(name, value, lo, hi)
    return int(value)


class PrintEnv(Env):
    """Print slices with closed-loop speed and offset control (base of Outline/InfillEnv).

    Args (lengths mm, times s; all keyword):
      sim: SimConfig of the printer and ink (or None for the default), `material` a preset
        name overriding its material.
      slices: a SliceBatch to print, or None to build `dataset`/`split` (see
        `diwbench.data.load_slice_batch`; `dataset_kwargs` go to the dataset). The slices' bed
        size and resolution must equal the simulator's bed size and heightfield cells.
      flow_mm3_s: extrusion flow (pressure) of the task; None: the flow that lays the planned
        bead width at `planned_speed_mm_s`.
      noise: flow-noise amplitude (0 = off, 1 = as measured; the shipped Burg AR(3) fit).
      travel_substeps, final_settle_s: see the module docstring.
      coverage_threshold_mm: a bed pixel counts as covered above this height.
      deposit_view: the view's deposit channel, "coverage" (height > coverage_threshold_mm, 0/1),
        "height" (height / height_scale_mm clipped to [0, 1]) or "auto" (the default: coverage
        for the outline task, height for infill).
      height_scale_mm: height (mm) shown as 1.0 in the "height" deposit view.
      observe_action: add the last executed actions to the observation under "state",
        so that a memoryless policy knows the speed that laid the bead it sees.
      action_history: how many of the last executed actions "state" holds (K, 1 to 16;
        (2 K,), newest first): the view shows about 1.75 mm of bead behind the nozzle,
        which the last 5 or 6 steps laid.
      observe_bead: add to "state" (after the actions, if observed) the bead read across the
        planned path at 12 distances behind the nozzle (`diwbench.envs.bead_profile`, from the
        view): its width over the planned bead width (coverage view) or its cross-section over
        the planned one (height view), about 1 where the bead is as planned. It follows the
        bead around turns, where a band fixed behind the nozzle loses it.
      bead_mask_overlap: with observe_bead, report 0 (no bead read) at the points where the
        path runs back beside material it laid earlier (a hairpin, a thin wall printed out and
        back: `bead_profile.overlapped_points`, from the plan), whose read-out holds that
        material too; a controller then knows the read is not this bead's.
      hide_views: the view's channels to blank, for the observation ablations of Piovarci et
        al. 2022 (Table 1): a list of names from `observation.VIEWS`, "bed" (the deposit
        channel), "target", "path"; each named channel reads 0 everywhere, the others are
        unchanged (default []: none). Zeroed, not removed: the view keeps its (84, 84, 3) shape
        and channel order, so the same vision network (Brax's make_ppo_networks_vision, its
        first convolution over 3 channels) trains on every configuration, parameter for
        parameter, the channel indices that the bead read-out, the camera effects and the
        view-reading controllers use stay valid, and a policy bundle's observation_size holds
        (the shape cannot tell the ablation, so a policy's `check_env` compares the option).
        Not with observe_bead when "bed" is hidden: the read-out is taken from the bed channel.
      std_weight: infill only, weight (mm^2 per mm) of the height-std term of the score.
      reward: the reward form, "privileged" (the default), "immediate" or "delayed"
        (`diwbench.envs.reward.REWARD_FORMS`; the module docstring). It changes the reward
        only: observations, metrics and the state's whole-bed `score` are the same in all three.
      episode_limit: step limit suggested to training wrappers (`episode_length`).
      effects: physics the nominal step leaves out, {parameter: value} of
        `diwbench.envs.effects.PARAMS` (e.g. {"flow_gain": 1.2, "pressure_lag_s": 0.8});
        None or {} (the default), or every parameter at its off value: the nominal step.
    """

    task: str = ""

    def __init__(
        self,
        *,
        sim: SimConfig | None = None,
        material: str | None = None,
        slices: SliceBatch | None = None,
        dataset: str = "procedural",
        split: str = "train",
        dataset_kwargs: dict | None = None,
        slice_config: SliceConfig | None = None,
        flow_mm3_s: float | None = None,
        planned_speed_mm_s: float = 1.0,
        noise: float = 0.0,
        travel_substeps: int = 4,
        final_settle_s: float = 2.0,
        coverage_threshold_mm: float = WIDTH_THRESHOLD_MM,
        height_scale_mm: float = 0.5,
        deposit_view: str = "auto",
        observe_action: bool = False,
        action_history: int = 1,
        observe_bead: bool = False,
        bead_mask_overlap: bool = False,
        hide_views: list[str] | tuple[str, ...] = (),
        std_weight: float = 100.0,
        reward: str = "privileged",
        episode_limit: int = 1000,
        effects: dict | None = None,
        task_id: str = "",
    ):
        if self.task not in route_lib.TASKS:
            raise TypeError("use OutlineEnv or InfillEnv (or diwbench.make)")
        cfg = sim or SimConfig()
        if not isinstance(cfg, SimConfig):
            raise ValueError(f"sim must be a SimConfig, got {type(cfg).__name__}")
        if material is not None:
            cfg = cfg.replace(material=material)
        self.sim = Simulator(cfg)
        cfg = self.sim.config
        self.task_id = task_id
        self.planned_speed_mm_s = _number("planned_speed_mm_s", planned_speed_mm_s, MIN_SPEED_MM_S, MAX_SPEED_MM_S, "mm/s")
        self.noise_amplitude = _number("noise", noise, 0.0, 10.0)
        self.travel_substeps = _integer("travel_substeps", travel_substeps, 1, cfg.substeps - 1)
        self.final_settle_s = _number("final_settle_s", final_settle_s, 0.0, 600.0, "s")
        self.coverage_threshold_mm = _number("coverage_threshold_mm", coverage_threshold_mm, 1e-4, 1.0, "mm")
        self.height_scale_mm = _number("height_scale_mm", height_scale_mm, 1e-3, 10.0, "mm")
        if deposit_view not in DEPOSIT_VIEWS:
            raise ValueError(f"deposit_view must be one of {list(DEPOSIT_VIEWS)}, got {deposit_view!r}")
        if deposit_view == "auto":
            deposit_view = "coverage" if self.task == "outline" else "height"
        self.deposit_view = deposit_view
        if not isinstance(observe_action, bool):
            raise ValueError(f"observe_action must be true or false, got {observe_action!r}")
        self.observe_action = observe_action
        self.action_history = _integer("action_history", action_history, 1, MAX_ACTION_HISTORY)
        if self.action_history > 1 and not observe_action:
            raise ValueError(f"action_history ({self.action_history}) sets how many actions the observation's "
                             "state holds: it needs observe_action=true")
        if not isinstance(observe_bead, bool):
            raise ValueError(f"observe_bead must be true or false, got {observe_bead!r}")
        self.observe_bead = observe_bead
        if not isinstance(bead_mask_overlap, bool):
            raise ValueError(f"bead_mask_overlap must be true or false, got {bead_mask_overlap!r}")
        if bead_mask_overlap and not observe_bead:
            raise ValueError("bead_mask_overlap masks the observe_bead read-out: it needs observe_bead=true")
        self.bead_mask_overlap = bead_mask_overlap
        self.hide_views = check_hide_views(hide_views)
        if observe_bead and "bed" in self.hide_views:
            raise ValueError("observe_bead reads the bead from the view's bed channel, which hide_views=[\"bed\"] "
                             "blanks: the no-bed ablation needs observe_bead=false")
        self.std_weight = _number("std_weight", std_weight, 0.0, 1e6, "mm^2/mm")
        self.reward_form = reward_lib.check_reward_form(reward)
        self.episode_limit = _integer("episode_limit", episode_limit, 1, 1_000_000)
        self.effect_values = effects_lib.check_effects(effects)
        self.effects = effects_lib.Effects.from_values(self.effect_values) if self.effect_values else None
        if slices is None:
            if slice_config is None:
                slice_config = SliceConfig(bed_size_mm=cfg.bed_size_mm, resolution=cfg.bed_cells,
                                           print_height_mm=cfg.print_height_mm)
            slices, report = load_slice_batch(dataset, split=split, config=slice_config, **(dataset_kwargs or {}))
            self.slice_report = report.summary()
        else:
            if not isinstance(slices, SliceBatch):
                raise ValueError(f"slices must be a SliceBatch, got {type(slices).__name__}")
            self.slice_report = {"split_id": slices.dataset_id, "built": slices.n_slices}
        if abs(slices.bed_size_mm - cfg.bed_size_mm) > 1e-6 or slices.resolution != cfg.bed_cells:
            raise ValueError(
                f"slices: bed {slices.bed_size_mm} mm at {slices.resolution} px does not match the "
                f"simulator's sim.bed_size_mm={cfg.bed_size_mm} at sim.bed_cells={cfg.bed_cells}; "
                f"slice with SliceConfig(bed_size_mm={cfg.bed_size_mm}, resolution={cfg.bed_cells})"
            )
        self.slices = slices
        self.split = split
        self.bead_width_mm = float(slices.bead_width_mm)
        self.flow_mm3_s = (
            volume_flow_mm3_s(self.planned_speed_mm_s, self.bead_width_mm, cfg.print_height_mm)
            if flow_mm3_s is None else _number("flow_mm3_s", flow_mm3_s, 0.0, 10.0, "mm^3/s")
        )
        self.routes = route_lib.build_routes(slices, self.task)
        self.pixel_area_mm2 = reward_lib.pixel_area_mm2(cfg.bed_size_mm, cfg.bed_cells)
        self.reward_scale = 1.0 / (self.bead_width_mm * STEP_MM)
        self.noise_params = flow_noise.load_flow_noise(amplitude=self.noise_amplitude)
        self._lift_mm = 1.0

    # ---- Brax Env interface -------------------------------------------------------------------
    @property
    def observation_size(self):
        size = {PIXELS_KEY: (84, 84, 3)}
        n = (2 * self.action_history if self.observe_action else 0) + (BEAD_POINTS if self.observe_bead else 0)
        if n:
            size[STATE_KEY] = (n,)
        return size

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def n_slices(self) -> int:
        return self.slices.n_slices

    def reset(self, rng: jax.Array) -> State:
        """A new episode: a slice drawn uniformly from the split, a fresh noise draw."""
        k_slice, k_episode = jax.random.split(rng)
        index = jax.random.randint(k_slice, (), 0, self.n_slices, dtype=jnp.int32)
        return self.reset_to(k_episode, index)

    def reset_to(self, rng: jax.Array, slice_index) -> State:
        """A new episode on slice `slice_index` (int or traced int32); the noise draw and the
        simulator's randomness come from `rng` only, so two policies given the same rng see the
        same flow noise."""
        if isinstance(slice_index, numbers.Integral) and not 0 <= int(slice_index) < self.n_slices:
            raise ValueError(f"slice_index must be in [0, {self.n_slices}), got {slice_index}")
        index = jnp.asarray(slice_index, jnp.int32)
        route = route_lib.take(self.routes, index)
        k_sim, k_noise, k_ep = jax.random.split(rng, 3)
        xy, _ = route_lib.point_at(route, route.first_s)
        nozzle = jnp.concatenate([xy, jnp.array([self.sim.config.print_height_mm])])
        sim_state = self.sim._init(k_sim, nozzle)
        pstate = PrintState(
            sim=sim_state, slice_index=index, s=route.first_s, offset=jnp.zeros(()),
            noise=self.noise_params.init(k_noise), score=jnp.zeros(()), steps=jnp.zeros((), jnp.int32),
            key=k_ep, recent_actions=jnp.tile(self._initial_action()[None], (self.action_history, 1)),
            run_start_s=jnp.zeros(()),
        )
        deposit = sim_state.heightfield  # the empty bed: no particle is active yet
        C, T = self._coverage(deposit), self._target(route)
        obs = self._observation(pstate, route, deposit, T, self.effects)
        metrics = self._metrics(pstate, route, deposit, C, T, jnp.ones(()))
        return State(pipeline_state=pstate, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=metrics, info={})

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (see the module docstring); done envs stay done and do not move."""
        noise_state, factor = self.noise_params.step(state.pipeline_state.noise, STEP_MM)
        return self._fresh_brax_restart(self._step(state, action, noise_state, factor))

    def _fresh_brax_restart(self, state: State) -> State:
        """Brax's `AutoResetWrapper` (which `brax.envs.create` and `ppo.train` without a
        `wrap_env_fn` put around an env) restarts a finished env from the state it cached at the
        first reset, state.info["first_pipeline_state"] and ["first_obs"]: every episode would
        reprint the first slice under the same noise. Where those keys are present, each step
        stores a fresh reset there (a slice and noise draw of its own, keyed by the episode's key
        and step count), so that the wrapper's restart is a new episode, as `reset` would draw
        it. The reset is computed on every step (under vmap a branch would compute it anyway),
        so this path costs about a reset per step; `diwbench.envs.wrappers.wrap_for_training`
        resets only the envs that finished and is the faster choice for training."""
        if BRAX_FIRST_STATE not in state.info:
            return state
        ps: PrintState = state.pipeline_state
        fresh = self.reset(jax.random.fold_in(ps.key, ps.steps))
        info = {**state.info, BRAX_FIRST_STATE: fresh.pipeline_state, BRAX_FIRST_OBS: fresh.obs}
        return state.replace(info=info)

    def step_with_flow(self, state: State, action: jax.Array, flow_factor) -> State:
        """`step` with the step's flow factor given (a multiple of the nominal flow, () >= 0)
        instead of drawn from the flow noise: for replaying a recording under a model of its
        flow. The noise state is left as it was."""
        factor = jnp.maximum(jnp.asarray(flow_factor, jnp.float32), 0.0)
        return self._step(state, action, state.pipeline_state.noise, factor)

    def step_with_effects(self, state: State, action: jax.Array, effects: effects_lib.Effects,
                          flow_factor=1.0) -> State:
        """`step_with_flow` under the given `effects` (a `diwbench.envs.effects.Effects`, may be
        traced and batched) instead of the env's own: for fitting the physics a recording shows
        (`diwbench.mismatch`)."""
        factor = jnp.maximum(jnp.asarray(flow_factor, jnp.float32), 0.0)
        return self._step(state, action, state.pipeline_state.noise, factor, effects)

    def _step(self, state: State, action: jax.Array, noise_state, factor, effects=None) -> State:
        ps: PrintState = state.pipeline_state
        cfg = self.sim.config
        fx = self.effects if effects is None else effects
        route = route_lib.take(self.routes, ps.slice_index)
        action = jnp.clip(jnp.nan_to_num(jnp.asarray(action, jnp.float32)), -1.0, 1.0)
        speed = action_speed(action[0])
        offset = MAX_OFFSET_MM * action[1]
        finished = state.done > 0.5

        adv = route_lib.advance(route, ps.s, STEP_MM, offset)
        target = jnp.concatenate([adv.xy, jnp.array([cfg.print_height_mm])])
        run_done, path_done, s_next, next_xy = adv.run_done, adv.path_done, adv.s_next, adv.next_xy

        exit_speed = jnp.where(run_done, 0.0, speed)
        landing_z, spread_scale = None, None
        if fx is None:
            flow = jnp.where(finished, 0.0, self.flow_mm3_s * factor)
        else:  # the effects' terms (diwbench.envs.effects)
            xy = effects_lib.backlash(fx, ps.sim.nozzle_pos[:2], adv.xy)
            target = jnp.concatenate([xy, effects_lib.nozzle_z(fx, xy, cfg.print_height_mm, cfg.bed_size_mm)[None]])
            next_xy = effects_lib.backlash(fx, xy, next_xy)
            landing_z = effects_lib.nozzle_z(fx, next_xy, cfg.print_height_mm, cfg.bed_size_mm)
            duration = gantry.plan_move(ps.sim.nozzle_pos, target, ps.sim.nozzle_speed, speed, exit_speed,
                                        cfg.gantry_max_speed_mm_s, cfg.gantry_max_accel_mm_s2).duration
            gain, extra = effects_lib.flow_terms(fx, ps.sim.time - ps.run_start_s, ps.sim.time, duration, run_done)
            flow = jnp.where(finished, 0.0, self.flow_mm3_s * factor * gain + extra)
            factor = factor * gain + extra / max(self.flow_mm3_s, 1e-9)
            spread_scale = fx.spreading_factor
        # A finished env holds still: a zero-length move of no duration.
        target = jnp.where(finished, ps.sim.nozzle_pos, target)
        # Then travel to the next run (to next_xy), or settle at the end of the path, or nothing.
        settle = jnp.where(path_done & ~finished, self.final_settle_s, 0.0)
        travel = run_done & ~path_done & ~finished
        sim_state = self._advance(ps.sim, target, speed, exit_speed, flow, next_xy, travel,
                                  path_done & ~finished, settle, landing_z=landing_z, spread_scale=spread_scale)
        if fx is not None:
            sim_state = sim_state.replace(
                heightfield=effects_lib.evaporate(fx, sim_state.heightfield, sim_state.time - ps.sim.time))

        deposit, C, T, score = self._deposit_and_score(sim_state, route)
        if self.reward_form == "privileged":
            reward = jnp.where(finished, 0.0, (score - ps.score) * self.reward_scale)
        elif self.reward_form == "immediate":
            reward = jnp.where(finished, 0.0, self._immediate_gain(ps, route, adv, target, deposit, C, T))
        else:  # delayed: the episode's score (reset scores 0), once, at its end
            steps = ps.steps + 1
            last = ~finished & ((path_done & (steps <= self.episode_limit)) | (steps == self.episode_limit))
            reward = jnp.where(last, score * self.reward_scale, 0.0)
        s_after = jnp.where(finished, ps.s, s_next)
        new_ps = ps.replace(
            sim=sim_state, s=s_after, offset=jnp.where(travel, 0.0, offset),
            noise=jax.tree_util.tree_map(lambda a, b: jnp.where(finished, a, b), ps.noise, noise_state),
            score=score, steps=ps.steps + jnp.where(finished, 0, 1),
            recent_actions=jnp.where(finished, ps.recent_actions,
                                     jnp.concatenate([action[None], ps.recent_actions[:-1]])),
            run_start_s=jnp.where(travel, sim_state.time, ps.run_start_s),
        )
        obs = self._observation(new_ps, route, deposit, T, fx)
        metrics = self._metrics(new_ps, route, deposit, C, T, jnp.where(finished, 1.0, factor))
        done = jnp.asarray(path_done | finished, jnp.float32)
        return state.replace(pipeline_state=new_ps, obs=obs, reward=reward, done=done, metrics=metrics)

    # ---- parts of a step ----------------------------------------------------------------------
    def _advance(self, st: SimState, target, feed, exit_speed, flow, next_xy, travel, lift_only,
                 settle_s, landing_z=None, spread_scale=None) -> SimState:
        """The simulator's part of a step, one `Simulator.move` of `substeps` substeps: the
        printing move to `target` (mm) at `feed` (mm/s), arriving at `exit_speed`, extruding
        `flow` (mm^3/s); then, if `travel`, the travel (lift, straight move, lower; no flow) to
        `next_xy`, or, if `lift_only`, a lift and a wait of `settle_s` (s), in the move's last
        `travel_substeps` substeps (so every step takes the same number of substeps under vmap
        and none is spent on phases that do not happen). landing_z: the nozzle's height where
        the travel lands (None: the print height); spread_scale: see `Simulator.move`."""
        cfg = self.sim.config
        up = jnp.array([0.0, 0.0, self._lift_mm])
        lifted = target + up
        landing = jnp.concatenate([next_xy, jnp.array([cfg.print_height_mm]) if landing_z is None else landing_z[None]])
        waypoints = jnp.stack([
            lifted,
            jnp.where(travel, landing + up, lifted),
            jnp.where(travel, landing, lifted),
        ])
        follow_up = gantry.plan_travel(target, waypoints, settle_s, travel | lift_only,
                                       cfg.gantry_max_speed_mm_s, cfg.gantry_max_accel_mm_s2)
        return self.sim.move(st, target, feed, exit_speed, flow, travel=follow_up,
                             travel_substeps=self.travel_substeps, spread_scale=spread_scale)

    def _deposit_and_score(self, sim_state: SimState, route):
        """The deposit (n, n) mm, its coverage C, the target T and the whole-bed score (mm^2)."""
        deposit = self.sim.deposit(sim_state)
        C, T = self._coverage(deposit), self._target(route)
        return deposit, C, T, self._score(deposit, C, T)

    def _immediate_gain(self, ps: PrintState, route, adv, target, deposit, C, T):
        """The immediate reward of a step: the change of the score of the bed inside the view
        window W (`reward.view_window`: the camera's 3.5 mm square, the nozzle's masked centre
        included, at the end of the step's printing move `target`, turned along the segment just
        printed), from the deposit before the step to `deposit` (R, R) mm after it, over one
        step's bead area. Material moving outside W is not scored."""
        cfg = self.sim.config
        _, d = route_lib.point_at(route, adv.s_new)
        window = reward_lib.view_window(cfg.bed_cells, cfg.bed_size_mm, target[:2], jnp.arctan2(d[1], d[0]), VIEW_MM)
        before = self.sim.deposit(ps.sim)
        T_w = T * window
        new = self._score(deposit, C * window, T_w)
        old = self._score(before, self._coverage(before) * window, T_w)
        return (new - old) * self.reward_scale

    def _coverage(self, deposit):
        return reward_lib.coverage(deposit, self.coverage_threshold_mm)

    def _target(self, route):
        return route.target.astype(jnp.float32)

    def _score(self, deposit, C, T):
        if self.task == "infill":
            return reward_lib.infill_score(C, T, deposit, self.pixel_area_mm2, std_weight=self.std_weight)
        return reward_lib.outline_score(C, T, self.pixel_area_mm2)

    def _initial_action(self) -> jax.Array:
        """(2,) the `last_action` of a fresh episode: the planned speed, offset 0."""
        return jnp.array([speed_action(self.planned_speed_mm_s), 0.0], jnp.float32)

    def _observation(self, ps: PrintState, route, deposit, T, fx=None):
        return self._observe(route, deposit, T, ps.s, ps.sim.nozzle_pos[:2], ps.recent_actions, fx)

    def observe(self, deposit, slice_index, s, nozzle_xy, recent_actions) -> dict[str, jax.Array]:
        """The observation the env gives of `deposit` (R, R) heights in mm (the bed image, as
        `Simulator.deposit`) while printing slice `slice_index` at arc length `s` (mm) along its
        route, the nozzle at `nozzle_xy` (2,) mm, after the actions `recent_actions` (K, 2),
        newest first (K = action_history). The env's own step builds its observation with this
        function; a printer's camera (`diwbench.camera.observe`) builds its policy's input with
        it too, from a deposit estimated from a frame. The env's camera effects (`effects`:
        camera offset, gain and bias) are left out here: they stand for a camera's own errors,
        which a frame already has. Pure; jit/vmap-able."""
        route = route_lib.take(self.routes, jnp.asarray(slice_index, jnp.int32))
        return self._observe(route, jnp.asarray(deposit, jnp.float32), self._target(route), jnp.asarray(s, jnp.float32),
                             jnp.asarray(nozzle_xy, jnp.float32), jnp.asarray(recent_actions, jnp.float32))

    def _observe(self, route, deposit, T, s, nozzle_xy, recent_actions, fx=None):
        heading = route_lib.heading_at(route, s)
        threshold = self.coverage_threshold_mm if self.deposit_view == "coverage" else None
        centre = nozzle_xy if fx is None else effects_lib.camera_centre(fx, nozzle_xy)
        obs = pixels_observation(
            deposit, T, route.path.astype(jnp.float32), centre,
            heading, bed_size_mm=self.sim.config.bed_size_mm, height_threshold_mm=threshold,
            height_scale_mm=self.height_scale_mm, state=recent_actions.reshape(-1) if self.observe_action else None,
        )
        if fx is not None:
            lo, hi = mask_bounds(VIEW_PIXELS, MASK_FRACTION)
            keep = jnp.ones((VIEW_PIXELS, VIEW_PIXELS), bool).at[lo:hi, lo:hi].set(False)
            view = obs[PIXELS_KEY]
            obs[PIXELS_KEY] = view.at[..., 0].set(effects_lib.camera_response(fx, view[..., 0], keep))
        if self.observe_bead:
            bead = self._bead_profile(obs[PIXELS_KEY][..., 0], route, s, nozzle_xy, heading)
            obs[STATE_KEY] = jnp.concatenate([obs[STATE_KEY], bead]) if STATE_KEY in obs else bead
        if self.hide_views:  # last: every channel above is computed as without the ablation
            obs[PIXELS_KEY] = hide_channels(obs[PIXELS_KEY], self.hide_views)
        return obs

    def _bead_profile(self, channel, route, s, nozzle_xy, heading) -> jax.Array:
        """(BEAD_POINTS,) the observe_bead read-out, about 1 for the planned bead (see __init__)."""
        if self.deposit_view == "coverage":
            read = bead_profile_lib.bead_profile(channel, route, s, nozzle_xy, heading) / self.bead_width_mm
        else:
            planned_mm2 = self.flow_mm3_s / self.planned_speed_mm_s  # planned cross-section
            area = bead_profile_lib.bead_profile(channel, route, s, nozzle_xy, heading, scale=self.height_scale_mm)
            read = area / planned_mm2
        if self.bead_mask_overlap:
            read = jnp.where(bead_profile_lib.overlapped_points(route, s, bead_width_mm=self.bead_width_mm), 0.0, read)
        return read

    def _metrics(self, ps: PrintState, route, deposit, C, T, factor) -> dict[str, jax.Array]:
        out = metrics_lib.average_offset(C, T, route.outline_length, self.pixel_area_mm2)
        out["height_std_um"] = metrics_lib.height_std_um(deposit, C, T)
        span = jnp.maximum(route.total - route.first_s, 1e-6)
        out["progress"] = jnp.clip((ps.s - route.first_s) / span, 0.0, 1.0)
        out["flow_factor"] = jnp.asarray(factor, jnp.float32)
        return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description of the environment (for run records)."""
        cfg = self.sim.config
        return {
            "task_id": self.task_id, "task": self.task, "material": cfg.material.name,
            "noise": self.noise_amplitude, "flow_mm3_s": self.flow_mm3_s,
            "planned_speed_mm_s": self.planned_speed_mm_s, "bead_width_mm": self.bead_width_mm,
            "n_slices": self.n_slices, "split": self.split, "slices": self.slice_report.get("split_id"),
            "pool_size": cfg.pool_size, "bed_size_mm": cfg.bed_size_mm, "bed_cells": cfg.bed_cells,
            "substeps": cfg.substeps, "travel_substeps": self.travel_substeps,
            "final_settle_s": self.final_settle_s, "episode_limit": self.episode_limit,
            "deposit_view": self.deposit_view, "observe_action": self.observe_action,
            "action_history": self.action_history, "observe_bead": self.observe_bead,
            "bead_mask_overlap": self.bead_mask_overlap, "hide_views": list(self.hide_views),
            "effects": dict(self.effect_values), "reward": self.reward_form, "std_weight": self.std_weight,
        }


class OutlineEnv(PrintEnv):
    """Print the slice's outline rings; target = the one-bead band inside the boundary."""

    task = "outline"


class InfillEnv(PrintEnv):
    """Print the whole slice (outline, then zig-zag infill); target = the filled slice, with
    the height-std term in the score."""

    task = "infill"
