"""Controllers by name, for the command-line tools (`diwbench run --policy`, `diwbench evaluate`,
`diwbench compare`): each POLICY string gives a batched policy_fn(obs, key) -> actions.

    baseline | planner            the calibrated path planner (diwbench.control.planner)
    constant:SPEED_MM_S,OFFSET_MM a constant command
    width-feedback[:GAIN]         the width-feedback reference (diwbench.control.width_feedback)
    width-integral[:GAIN]         its integral form, which reads the last action (needs the env's
                                  observe_action; `needed_overrides` says so to the tools)
    width-integral-path[:GAIN]    the integral form reading the width across the path (the env's
                                  observe_bead profile) instead of view columns
    flow-estimate[:GAIN]          the speed set by the flow factor estimated from the bead's
                                  cross-section and the speeds that laid it
                                  (diwbench.control.flow_estimate; with --env bead_mask_overlap=true
                                  it skips the points that read two beads and prints at its centre
                                  speed where none is left)
    flow-oracle[:SPEED_MM_S]      the privileged flow oracle (diwbench.control.flow_oracle): the
                                  speed x the coming step's flow factor, which no observation
                                  shows; a bound, not a controller (default: the planner's speed)
    DIR | BUNDLE                  a PPO run directory (`diwbench train`, `python -m
                                  baselines.brax_ppo`), or its exported policy file
                                  (`diwbench export`, diwbench.control.bundle)
    package.module:factory        a user's own controller: `factory(env)` returns
                                  `policy(obs, key) -> action` for ONE observation (a dict of
                                  unbatched arrays) and one key, action (2,) in [-1, 1], in JAX;
                                  the tools batch it with jax.vmap. `factory.env_overrides` (a
                                  dict, optional) names the observation options it needs
                                  (e.g. {"observe_action": True}). docs/leaderboard.md has an example.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Any, Callable

_FACTORY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*")


def is_factory(text: str) -> bool:
    """True if the POLICY string has the form package.module:factory (a user's controller)."""
    builtin = _builtin(text) is not None  # "constant:fast" is a bad constant, not a module
    return bool(_FACTORY.fullmatch(text)) and not builtin and not os.path.exists(text)


def load_factory(text: str) -> Callable:
    """The factory that "package.module:factory" names; ValueError naming what is missing."""
    import importlib

    module_name, attr = text.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"policy {text!r}: cannot import module {module_name!r} ({err}); is it on PYTHONPATH?") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"policy {text!r}: module {module_name!r} has no callable {attr!r}")
    return factory


def factory_digest(text: str) -> str:
    """sha256 of the source file of the module that "package.module:factory" names (a record's
    policy digest)."""
    import hashlib
    import inspect
    import sys

    load_factory(text)
    path = inspect.getsourcefile(sys.modules[text.split(":")[0]])
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def is_checkpoint(text: str) -> bool:
    """True if the POLICY string names a PPO run directory or an exported policy bundle file."""
    from diwbench.control import bundle as policy_bundle

    return os.path.isdir(text) or policy_bundle.is_bundle(text)


def needed_overrides(policies: list[str]) -> dict[str, Any]:
    """The `diwbench.make` overrides that the POLICY strings need of their env (the integral
    width feedback reads the observed last action: observe_action=True; the flow estimate its
    `ENV_OVERRIDES`)."""
    out = {}
    for p in policies:
        b = _builtin(p)
        if b is not None and b.overrides is not None:
            out.update(b.overrides())
    for p in policies:
        if is_factory(p):
            extra = getattr(load_factory(p), "env_overrides", {}) or {}
            if not isinstance(extra, dict):
                raise ValueError(f"policy {p!r}: its env_overrides must be a dict, got {type(extra).__name__}")
            out.update(extra)
    return out


def checkpoint_overrides(policies: list[str]) -> dict[str, Any]:
    """The `diwbench.make` overrides (less the split) that the checkpoints among `policies` were
    trained with; {} for none; ValueError naming both if two checkpoints differ."""
    from diwbench.control.checkpoint import find_run_config, run_env_overrides

    found = {text: run_env_overrides(find_run_config(text)) for text in policies if is_checkpoint(text)}
    if len({repr(sorted(o.items())) for o in found.values()}) > 1:
        raise ValueError(f"the checkpoints were trained with different env overrides: {found}; pass --env")
    return next(iter(found.values()), {})


def env_overrides_for(policies: list[str], given: dict[str, Any] | None = None) -> dict[str, Any]:
    """The env overrides to print `policies` with: `given` (None: those of a checkpoint among
    them, `checkpoint_overrides`), plus what a named controller needs (`needed_overrides`)."""
    base = checkpoint_overrides(policies) if given is None else dict(given)
    return {**needed_overrides(policies), **base}


def _gain(text: str, default: float, what: str = "GAIN") -> float:
    """The number after NAME: in a POLICY string (`default` without one); ValueError naming it."""
    if ":" not in text:
        return default
    name, value = text.split(":", 1)
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"policy {text!r}: expected {name}:{what}, e.g. {name}:0.5") from None


def constant_command(text: str) -> tuple[float, float]:
    """(speed mm/s, offset mm) of a "constant:SPEED_MM_S,OFFSET_MM" string; ValueError naming it otherwise."""
    try:
        speed, offset = (float(x) for x in text[len("constant:"):].split(","))
    except ValueError:
        raise ValueError(f"policy {text!r}: expected constant:SPEED_MM_S,OFFSET_MM, e.g. constant:1.0,0.0") from None
    return speed, offset


def parse_policy(text: str, env) -> tuple[Callable, dict[str, Any]]:
    """(policy_fn(obs, key) -> actions, a JSON-ready description) for a POLICY string; ValueError
    naming the string and the accepted forms otherwise."""
    b = _builtin(text)
    if b is not None:
        if not b.matches(text):
            raise ValueError(f"policy {text!r}: {text.split(':')[0]} takes no arguments; expected {b.form}")
        return b.make(text, env)
    if is_factory(text):
        return _factory_policy(text, env), {"policy": "factory", "factory": text, "digest": factory_digest(text)}
    if is_checkpoint(text):
        import jax

        from diwbench.control.checkpoint import load_policy

        policy = load_policy(text)  # deterministic: the key does not change its actions
        policy.check_env(env)
        key0 = jax.random.PRNGKey(0)
        hyper = (policy.run or {}).get("hyperparameters") or {}
        return ((lambda obs, key=None: policy.batched(obs, key0 if key is None else key)),
                {"policy": "checkpoint", "checkpoint": os.path.abspath(text), "step": policy.step,
                 "trained_on": (policy.run or {}).get("task"), "action_center": hyper.get("action_center"),
                 "num_timesteps": hyper.get("num_timesteps")})
    raise ValueError(f"policy {text!r}: expected {', '.join(b.form for b in BUILTINS)}, an existing checkpoint "
                     "directory, a policy bundle file or package.module:factory")


def _planner(text, env):
    from diwbench.control import planner

    return planner.make_policy(env), {"policy": "baseline"}


def _constant(text, env):
    from diwbench.control import planner

    speed, offset = constant_command(text)
    return planner.constant_policy(speed, offset), {"policy": "constant", "speed_mm_s": speed, "offset_mm": offset}


def _width_feedback(text, env):
    from diwbench.control import width_feedback

    gain = _gain(text, width_feedback.DEFAULT_GAIN)
    return width_feedback.make_policy(env, gain), {"policy": "width-feedback", "gain": gain}


def _width_integral(text, env):
    from diwbench.control import width_feedback

    gain = _gain(text, width_feedback.DEFAULT_INTEGRAL_GAIN)
    return width_feedback.make_integral_policy(env, gain), {"policy": "width-integral", "gain": gain}


def _width_integral_path(text, env):
    from diwbench.control import width_feedback

    gain = _gain(text, width_feedback.DEFAULT_INTEGRAL_GAIN)
    return width_feedback.make_path_integral_policy(env, gain), {"policy": "width-integral-path", "gain": gain}


def _flow_estimate(text, env):
    from diwbench.control import flow_estimate

    gain = _gain(text, flow_estimate.DEFAULT_GAIN)
    rec = flow_estimate.centre_record(env, gain)
    return flow_estimate.from_record(rec), {"policy": "flow-estimate", "gain": gain,
                                            "centre_factor": flow_estimate.DEFAULT_CENTRE_FACTOR,
                                            "fallback": rec["fallback"]}


def _flow_estimate_overrides():
    from diwbench.control.flow_estimate import ENV_OVERRIDES

    return dict(ENV_OVERRIDES)


def _flow_oracle(text, env):
    from diwbench.control import calibration, flow_oracle

    speed = _gain(text, 0.0, "SPEED_MM_S") or calibration.speed_for(env)
    return flow_oracle.oracle_policy(env, speed), {"policy": "flow-oracle", "speed_mm_s": speed, "privileged": True}


@dataclass(frozen=True)
class Builtin:
    """A built-in controller's POLICY form: `names` (the string, or NAME:ARGS where `args`),
    `form` (its help text), `make(text, env) -> (policy_fn, description)`, and `overrides()`
    (the env overrides it needs, or None)."""

    names: tuple[str, ...]
    form: str
    make: Callable[[str, Any], tuple[Callable, dict[str, Any]]]
    args: bool = True
    overrides: Callable[[], dict[str, Any]] | None = None

    def matches(self, text: str) -> bool:
        return any(text == n or (self.args and text.startswith(n + ":")) for n in self.names)


BUILTINS = (
    Builtin(("baseline", "planner"), "baseline", _planner, args=False),
    Builtin(("constant",), "constant:SPEED,OFFSET", _constant),
    Builtin(("width-feedback",), "width-feedback[:GAIN]", _width_feedback),
    Builtin(("width-integral",), "width-integral[:GAIN]", _width_integral,
            overrides=lambda: {"observe_action": True}),
    Builtin(("width-integral-path",), "width-integral-path[:GAIN]", _width_integral_path,
            overrides=lambda: {"observe_action": True, "observe_bead": True}),
    Builtin(("flow-estimate",), "flow-estimate[:GAIN]", _flow_estimate, overrides=_flow_estimate_overrides),
    Builtin(("flow-oracle",), "flow-oracle[:SPEED]", _flow_oracle),
)
"""The built-in controllers: the one table that parse_policy, needed_overrides, is_factory and
POLICY_HELP read."""

POLICY_HELP = " | ".join(b.form for b in BUILTINS) + " | CHECKPOINT_DIR | POLICY_BUNDLE | package.module:factory"


def _builtin(text: str) -> Builtin | None:
    """The built-in whose name the POLICY string carries ("constant:fast" is the constant, if
    a bad one), or None."""
    head = text.split(":")[0]
    return next((b for b in BUILTINS if b.matches(text) or head in b.names), None)


def _factory_policy(text: str, env) -> Callable:
    """The batched policy_fn of a user's factory: its per-observation policy under jax.vmap, each
    env with a key of its own; ValueError naming the factory if it fails or returns a bad action."""
    import jax
    import jax.numpy as jnp

    try:
        single = load_factory(text)(env)
    except ValueError:
        raise
    except Exception as err:
        raise ValueError(f"policy {text!r}: the factory failed on the env: {type(err).__name__}: {err}") from None
    if not callable(single):
        raise ValueError(f"policy {text!r}: the factory must return policy(obs, key) -> action, got {single!r}")
    obs0 = {k: jnp.zeros(tuple(v), jnp.float32) for k, v in env.observation_size.items()}
    try:
        out = jax.eval_shape(single, obs0, jax.random.PRNGKey(0))
    except Exception as err:
        raise ValueError(f"policy {text!r}: policy(obs, key) fails on one observation {dict(env.observation_size)}: "
                         f"{type(err).__name__}: {err}") from None
    if getattr(out, "shape", None) != (2,):
        raise ValueError(f"policy {text!r}: policy(obs, key) must return one action of shape (2,) (speed, offset in "
                         f"[-1, 1]) for one observation, got {getattr(out, 'shape', out)}")

    def batched(obs, key):
        n = jax.tree_util.tree_leaves(obs)[0].shape[0]
        return jax.vmap(single)(obs, jax.random.split(key, n)).astype(jnp.float32)

    return batched
