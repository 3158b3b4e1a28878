"""The reward forms (diwbench.envs.reward.REWARD_FORMS: privileged, immediate, delayed) and the
infill score's std weight, on a short deterministic print of the CPU-sized outline task.

The print: Outline-Tiny-v0 (no flow noise), slice 0 (a 2.5 mm square, one ring of 25 steps),
key PRNGKey(0), the action (0.1, 0) for 30 steps (the path ends at step 25, then the env holds
still). Each form's env compiles its own step (~30 s on the CPU), so those tests are slow.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diwbench
from diwbench.envs import reward as reward_lib
from diwbench.envs import route as route_lib
from diwbench.envs.observation import VIEW_MM

TASK = "Outline-Tiny-v0"
STEPS = 30
ACTION = (0.1, 0.0)
PATH_STEPS = 25  # 7.6 mm of ring in 0.315 mm steps
# The default (privileged) reward of this print as the code before the reward forms gave it
# (commit 0db68ac): its sum and first three rewards.
PINNED_RETURN = 20.037202835083008
PINNED_FIRST = (2.425595283508301, 0.6919642686843872, 0.7961308360099792)
# and of Infill-Tiny-v0's first 12 steps (PRNGKey(1), slice 0, actions (0.1 sin i, 0.3 cos i))
PINNED_INFILL_RETURN = -21.182758331298828


@functools.lru_cache(maxsize=None)
def printed(**overrides) -> tuple[object, dict[str, np.ndarray]]:
    """(env, per-step arrays) of the print: "reward", "done", "score" (whole-bed, mm^2), "steps",
    "s" (mm), "nozzle" (2,) mm, "deposit" (R, R) mm, each (STEPS + 1, ...) from the reset on
    (the reset's reward and done are 0), and "obs" (the view) and "metrics"."""
    env = diwbench.make(TASK, **overrides)
    state = jax.jit(env.reset_to)(jax.random.PRNGKey(0), 0)
    step = jax.jit(env.step)
    deposit = jax.jit(env.sim.deposit)
    rows = []
    for t in range(STEPS + 1):
        if t:
            state = step(state, jnp.array(ACTION, jnp.float32))
        ps = state.pipeline_state
        rows.append({"reward": state.reward, "done": state.done, "score": ps.score, "steps": ps.steps, "s": ps.s,
                     "nozzle": ps.sim.nozzle_pos[:2], "deposit": deposit(ps.sim), "obs": state.obs["pixels/view"],
                     **{f"metric/{k}": v for k, v in state.metrics.items()}})
    return env, {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}


# ---- configuration: fast ------------------------------------------------------------------------
def test_the_reward_forms_are_named():
    assert reward_lib.REWARD_FORMS == ("privileged", "immediate", "delayed")
    assert reward_lib.check_reward_form("delayed") == "delayed"


@pytest.mark.parametrize("value", ["late", "Privileged", 1, None])
def test_an_unknown_reward_form_is_refused_naming_the_key_and_the_forms(value):
    message = "reward must be one of \\['privileged', 'immediate', 'delayed'\\]"
    with pytest.raises(ValueError, match=message):
        reward_lib.check_reward_form(value)
    match = message if isinstance(value, str) else "override reward must be a string"
    with pytest.raises(ValueError, match=match):
        diwbench.make(TASK, reward=value)


def test_view_window_is_the_turned_view_square():
    R, L = 96, 6.0
    px = L / R
    centre, heading = np.array([3.1, 2.7]), 0.6
    w = np.asarray(reward_lib.view_window(R, L, jnp.asarray(centre), heading, VIEW_MM))
    c = (np.arange(R) + 0.5) * px
    dx, dy = c[None, :] - centre[0], c[:, None] - centre[1]
    u = dx * np.cos(heading) + dy * np.sin(heading)
    v = -dx * np.sin(heading) + dy * np.cos(heading)
    inside = (np.abs(u) <= VIEW_MM / 2) & (np.abs(v) <= VIEW_MM / 2)
    # the same pixels, but for rounding on the square's edges
    assert np.sum(w != inside) <= 4 and w.dtype == np.float32 and set(np.unique(w)) == {0.0, 1.0}
    assert abs(w.sum() * px * px - VIEW_MM ** 2) < 4 * VIEW_MM * px  # area to within the edge pixels
    # axis-aligned at the bed's centre: a square of pixel columns and rows about the centre
    w0 = np.asarray(reward_lib.view_window(R, L, jnp.array([3.0, 3.0]), 0.0, 1.0))
    cols = np.flatnonzero(w0.any(axis=0))
    assert w0.sum() == len(cols) ** 2 and np.allclose(c[cols].mean(), 3.0) and len(cols) == 16
    with pytest.raises(ValueError, match="view_mm"):
        reward_lib.view_window(R, L, jnp.zeros(2), 0.0, 0.0)


def test_the_immediate_window_turns_with_the_segment_just_printed():
    """A diagonal route: a 3 x 3 px blob near a corner of the turned view counts, a 2 x 2 px blob
    near a corner of the unturned square does not."""
    from tests.route_helpers import polyline_route

    env = diwbench.make(TASK, reward="immediate")
    cfg = env.sim.config
    px = cfg.bed_size_mm / cfg.bed_cells
    route = polyline_route([[1.0, 1.0], [5.0, 5.0]])
    # the state before the step: an empty bed (all the gain reads of it is its simulator state)
    ps = SimpleNamespace(sim=env.sim._init(jax.random.PRNGKey(0), jnp.array([1.0, 1.0, cfg.print_height_mm])))
    adv = route_lib.advance(route, jnp.float32(2.0), 0.315, 0.0)
    target = jnp.concatenate([adv.xy, jnp.array([cfg.print_height_mm])])
    centre, r = np.asarray(adv.xy), np.sqrt(0.5)
    deposit = np.zeros((cfg.bed_cells, cfg.bed_cells), np.float32)
    for (u, v), n in (((-1.6, 1.6), 3), ((2.4, 0.0), 2)):  # view coordinates (mm): along, left of travel
        x, y = centre + u * np.array([r, r]) + v * np.array([-r, r])
        ix, iy = int(x / px), int(y / px)
        deposit[iy:iy + n, ix:ix + n] = 0.1
    C = reward_lib.coverage(deposit, env.coverage_threshold_mm)
    T = jnp.ones_like(C)
    gain = env._immediate_gain(ps, route, adv, target, jnp.asarray(deposit), C, T)
    np.testing.assert_allclose(gain, 9 * px * px * env.reward_scale, rtol=1e-5)


# ---- the forms on a print: slow -------------------------------------------------------------------
@pytest.mark.slow
def test_the_default_reward_is_the_whole_bed_score_change_as_before():
    env, run = printed()
    assert env.reward_form == "privileged" and env.describe()["reward"] == "privileged"
    r = run["reward"][1:]
    np.testing.assert_allclose(r.sum(), PINNED_RETURN, rtol=1e-5)
    np.testing.assert_allclose(r[:3], PINNED_FIRST, rtol=1e-5)
    np.testing.assert_allclose(r, np.diff(run["score"]) * env.reward_scale, rtol=1e-5, atol=1e-6)
    assert int(run["steps"][-1]) == PATH_STEPS and np.all(r[PATH_STEPS:] == 0.0)


@pytest.mark.slow
def test_the_delayed_reward_is_the_final_score_once_at_the_end():
    env, run = printed(reward="delayed")
    _, priv = printed()
    r = run["reward"][1:]
    assert np.all(r[:PATH_STEPS - 1] == 0.0) and np.all(r[PATH_STEPS:] == 0.0)
    np.testing.assert_allclose(r[PATH_STEPS - 1], run["score"][PATH_STEPS] * env.reward_scale, rtol=1e-6)
    np.testing.assert_allclose(r.sum(), priv["reward"][1:].sum(), rtol=1e-5)  # the privileged episode's total
    # the form changes the reward only: the same prints, views, scores and metrics
    for k in run:
        if k != "reward":
            np.testing.assert_array_equal(run[k], priv[k], err_msg=k)


@pytest.mark.slow
def test_a_delayed_episode_cut_at_its_step_limit_is_paid_at_the_limit():
    limit = 10
    env, run = printed(reward="delayed", episode_limit=limit)
    r = run["reward"][1:]
    assert np.count_nonzero(r) == 1 and r[limit - 1] != 0.0
    np.testing.assert_allclose(r[limit - 1], run["score"][limit] * env.reward_scale, rtol=1e-6)


@pytest.mark.slow
def test_the_immediate_reward_scores_the_bed_inside_the_view_after_the_step():
    env, run = printed(reward="immediate")
    _, priv = printed()
    cfg = env.sim.config
    route = route_lib.take(env.routes, 0)
    T = np.asarray(route.target, np.float32)
    thr, pa = env.coverage_threshold_mm, env.pixel_area_mm2
    px = cfg.bed_size_mm / cfg.bed_cells
    c = (np.arange(cfg.bed_cells) + 0.5) * px
    expected = []
    for t in range(1, PATH_STEPS + 1):
        # one print run: the step's printing move ends where the nozzle stands after it, along the
        # segment that ends at the arc reached
        _, d = route_lib.point_at(route, jnp.asarray(run["s"][t]))
        h = float(np.arctan2(d[1], d[0]))
        x0, y0 = run["nozzle"][t]
        dx, dy = c[None, :] - x0, c[:, None] - y0
        u, v = dx * np.cos(h) + dy * np.sin(h), -dx * np.sin(h) + dy * np.cos(h)
        W = ((np.abs(u) <= VIEW_MM / 2) & (np.abs(v) <= VIEW_MM / 2)).astype(np.float32)

        def score(deposit, W=W):
            C = (deposit > thr).astype(np.float32) * W
            return (np.sum(C * T) - np.sum(C * (1.0 - T))) * pa

        expected.append((score(run["deposit"][t]) - score(run["deposit"][t - 1])) * env.reward_scale)
    r = run["reward"][1:]
    np.testing.assert_allclose(r[:PATH_STEPS], expected, rtol=1e-5, atol=1e-5)  # one pixel is 0.0074
    assert np.all(r[PATH_STEPS:] == 0.0)
    # the view holds what the step laid, so the two forms agree on most steps; they part where
    # the whole bed changes outside the view (the ring's start, spreading, the final settle)
    p = priv["reward"][1:PATH_STEPS + 1]
    assert np.median(np.abs(r[:PATH_STEPS] - p)) < 0.1 and not np.allclose(r[:PATH_STEPS], p, atol=1e-3)
    for k in run:  # the state's score stays the whole bed's; the print, views and metrics are the same
        if k != "reward":
            np.testing.assert_array_equal(run[k], priv[k], err_msg=k)


@pytest.mark.slow
def test_the_infill_std_weight_default_is_unchanged_and_its_term_moves_the_reward():
    """Infill-Tiny-v0's reward with std_weight as a spec override: the default (100 mm^2/mm)
    gives the rewards it gave before the reward forms, and another weight w moves each reward by
    -(w - 100) x the step's change of the height std (mm) over one step's bead area."""
    def run(**kw):
        env = diwbench.make("Infill-Tiny-v0", **kw)
        state = jax.jit(env.reset_to)(jax.random.PRNGKey(1), 0)
        step = jax.jit(env.step)
        out = []
        for i in range(12):
            state = step(state, jnp.array([0.1 * np.sin(i), 0.3 * np.cos(i)], jnp.float32))
            out.append((float(state.reward), float(state.metrics["height_std_um"]) / 1000.0))
        return env, np.array(out)

    env, base = run()
    np.testing.assert_allclose(base[:, 0].sum(), PINNED_INFILL_RETURN, rtol=1e-5)
    assert env.std_weight == 100.0 and env.describe()["std_weight"] == 100.0
    _, zero = run(std_weight=0.0)
    np.testing.assert_array_equal(zero[:, 1], base[:, 1])  # the same print
    d_std = np.diff(np.concatenate([[0.0], base[:, 1]]))
    np.testing.assert_allclose(base[:, 0] - zero[:, 0], -100.0 * d_std * env.reward_scale, rtol=1e-3, atol=1e-3)
