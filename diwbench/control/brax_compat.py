"""Compatibility fixes for brax 0.14.2 on jax >= 0.10; drop this module once Brax releases fixes.

Three problems, each with the smallest fix that leaves Brax's own code unchanged:

(a) `jax.device_put_replicated` was removed in jax 0.10 (accessing it raises AttributeError:
    "jax.device_put_replicated is deprecated ..."), but `brax.training.agents.ppo.train`,
    `brax.training.pmap.bcast_local_devices` and the SAC/APG trainers still call it
    (google/brax issue 671). `apply()` defines `jax.device_put_replicated` again, built on the
    public `jax.device_put` with a `NamedSharding` over the given devices: every leaf x becomes
    an array of shape (len(devices),) + x.shape whose slice i lives on devices[i], which is the
    layout `jax.pmap` expects for a replicated argument. Idempotent; a no-op when jax still has
    the function.

(b) `brax.training.agents.ppo.checkpoint.load_policy` fails on checkpoints written by
    `ppo.train` with `network_factory=make_ppo_networks_vision` (or any factory with a kernel
    initializer argument that defaults to None, such as `mean_kernel_init_fn`):
    `brax.training.checkpoint.save` leaves a None initializer as JSON null, and
    `load_config` looks every name of `_KERNEL_INIT_FN_KEYWORDS` up in
    `networks.KERNEL_INITIALIZER` unconditionally, so `KERNEL_INITIALIZER[None]` raises
    `KeyError: None`. The vision factory has further function-valued defaults that `save`
    does not name (`cnn_activation`, `cnn_kernel_init_fn`); `to_json_best_effort` writes them
    as their repr, which no factory can read back. `load_config` and `load_policy` here read
    the same files, turn null initializers back into None, and replace any function-valued
    entry that is not a registered name by the factory's own default (the value the network
    was trained with whenever that argument was not overridden, which is how diwbench
    trains: `baselines.brax_ppo` passes only registered names for those arguments).
    Past the KeyError, Brax's `get_network` would hand the vision networks the saved shapes as
    JSON lists (`(1,) + list` fails in their `init`), and what `ppo.train` saves as the
    observation size is a `specs.Array` of the last axis only; `load_policy` takes the true
    size as an argument or turns the saved one back into tuples (the shapes serve only the
    networks' `init`, which loading does not call).

(c) In a run of several processes, `brax.training.checkpoint.save` (called by `ppo.train` on
    process 0 alone) cannot write: its Orbax checkpointer waits for every process at a barrier,
    and Orbax refuses the host-local `jax.Array`s it is given ("Cannot serialize host local
    jax.Array ... in multi-host setting"), after which the run hangs in its next collective.
    `apply()` gives that save a checkpointer of the calling process alone that writes numpy
    values (`_patch_multihost_save`).
"""

from __future__ import annotations

import inspect
import json
from typing import Any, Callable, Sequence

_PATCH_MARK = "_diwbench_brax_compat"


def device_put_replicated(x: Any, devices: Sequence[Any]) -> Any:
    """Copies of `x` stacked along a new leading axis, copy i on devices[i].

    x: an array or pytree of arrays (shape S each); devices: a non-empty sequence of
    `jax.Device`. Returns arrays of shape (len(devices),) + S, sharded one slice per device.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = list(devices) if isinstance(devices, (list, tuple)) else devices
    if not isinstance(devices, list) or not devices:
        raise ValueError(f"devices must be a non-empty sequence of jax devices, got {devices!r}")
    n = len(devices)
    sharding = NamedSharding(Mesh(np.array(devices), ("replica",)), PartitionSpec("replica"))

    def put(leaf):
        leaf = jnp.asarray(leaf) if not isinstance(leaf, (np.ndarray, jax.Array)) else leaf
        if isinstance(leaf, np.ndarray):
            stacked = np.broadcast_to(leaf[None], (n,) + leaf.shape)
        else:
            stacked = jnp.broadcast_to(leaf[None], (n,) + leaf.shape)
        return jax.device_put(stacked, sharding)

    return jax.tree_util.tree_map(put, x)


setattr(device_put_replicated, _PATCH_MARK, True)


def needs_device_put_replicated() -> bool:
    """True when this jax lacks `jax.device_put_replicated` (the condition of fix (a))."""
    import jax

    try:
        getattr(jax, "device_put_replicated")
    except AttributeError:
        return True
    return False


def apply() -> bool:
    """Apply fixes (a) and (c) where needed; safe to call any number of times. Returns True if
    it patched anything."""
    import jax

    patched = _patch_multihost_save()
    if not needs_device_put_replicated():
        return patched
    jax.device_put_replicated = device_put_replicated  # type: ignore[attr-defined]
    return True


# ---------------------------------------------------------------------------------------------
# (c) checkpoints of a run over several processes


def _patch_multihost_save() -> bool:
    """(c) In a run of several processes Brax's PPO saves checkpoints from process 0 alone, and
    `brax.training.checkpoint.save` fails there in two ways:

    - it writes them with an Orbax checkpointer that waits for every process at a barrier, so
      process 0 would wait forever for the others (they skip the save);
    - the parameters it saves are host-local `jax.Array`s (`_unpmap` takes the first local
      shard of the pmapped state), and Orbax refuses any fully addressable `jax.Array` when
      jax.process_count() > 1 ("ValueError: Cannot serialize host local jax.Array ... in
      multi-host setting"). Process 0 then leaves training with that error while the other
      processes wait in the next collective (`pmap.assert_is_replicated`), and process 0's
      exit waits in turn at JAX's shutdown barrier: the run hangs instead of failing.

    Where jax.process_count() > 1, the save is given a checkpointer whose active processes are
    the calling one alone and that writes every `jax.Array` as the numpy array of its value (what
    `brax.training.checkpoint.load` restores in any case: it asks for `np.ndarray`s). Idempotent;
    a no-op in a single-process run."""
    import jax

    if jax.process_count() == 1:
        return False
    from brax.training import checkpoint as brax_checkpoint

    if getattr(brax_checkpoint.ocp, _PATCH_MARK, False):
        return False
    from orbax import checkpoint as ocp

    class _ThisProcessOnly:  # what brax's save reads of the module: PyTreeCheckpointer(), the rest as is
        def __getattr__(self, name):
            return getattr(ocp, name)

        @staticmethod
        def PyTreeCheckpointer():  # noqa: N802 (the name Brax calls)
            me = jax.process_index()
            options = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
            return _HostValuesCheckpointer(ocp.PyTreeCheckpointHandler(multiprocessing_options=options),
                                           multiprocessing_options=options)

    class _HostValuesCheckpointer(ocp.Checkpointer):
        def save(self, directory, *args, **kwargs):  # Brax: save(path, params, force=True, save_args=...)
            if args:
                args = (_host_values(args[0]), *args[1:])
            elif "item" in kwargs:
                kwargs["item"] = _host_values(kwargs["item"])
            if "save_args" in kwargs:  # the same tree as the item's
                kwargs["save_args"] = _state_dicts(kwargs["save_args"])
            return super().save(directory, *args, **kwargs)

    def _is_struct(x):
        return getattr(type(x), "_flax_dataclass", False)

    def _state_dicts(tree):
        """Flax struct dataclasses as their state dicts, which is how Orbax writes them; a numpy
        field may not stay numpy in the dataclass itself (Brax's UInt64 turns it back into a
        jax.Array)."""
        from flax import serialization

        return jax.tree_util.tree_map(lambda x: serialization.to_state_dict(x) if _is_struct(x) else x, tree,
                                      is_leaf=_is_struct)

    def _host_values(tree):
        import numpy as np

        return jax.tree_util.tree_map(lambda x: np.asarray(x) if isinstance(x, jax.Array) else x, _state_dicts(tree))

    shim = _ThisProcessOnly()
    setattr(shim, _PATCH_MARK, True)
    brax_checkpoint.ocp = shim
    return True


# ---------------------------------------------------------------------------------------------
# (b) loading PPO checkpoints of vision networks


def _function_defaults(factory: Callable) -> dict[str, Any]:
    """Default keyword values of `factory` (looking through functools.partial)."""
    out: dict[str, Any] = {}
    inner = getattr(factory, "func", None)
    if inner is not None:
        out.update(_function_defaults(inner))
    for p in inspect.signature(factory).parameters.values():
        if p.default is not inspect.Parameter.empty:
            out[p.name] = p.default
    return out


def load_config(checkpoint_step_dir, network_factory: Callable | None = None):
    """The `ppo_network_config.json` of a checkpoint step directory, as a ConfigDict Brax's
    `checkpoint.get_network` accepts (callables resolved, nulls kept as None)."""
    from brax.training import networks
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint
    from brax.training.agents.ppo import networks_vision
    from etils import epath
    from ml_collections import config_dict

    path = epath.Path(checkpoint_step_dir) / ppo_checkpoint._CONFIG_FNAME
    if not path.exists():
        raise ValueError(f"checkpoint: no {ppo_checkpoint._CONFIG_FNAME} in {checkpoint_step_dir}")
    if network_factory is None:
        network_factory = networks_vision.make_ppo_networks_vision
    defaults = _function_defaults(network_factory)
    loaded = json.loads(path.read_text())
    kwargs = loaded["network_factory_kwargs"]
    for name, value in list(kwargs.items()):
        default = defaults.get(name)
        if name.endswith("_init_fn"):
            if value is None:
                kwargs[name] = None
            elif isinstance(value, str) and value in networks.KERNEL_INITIALIZER:
                kwargs[name] = networks.KERNEL_INITIALIZER[value]
            else:  # a function written as its repr: not readable, the factory's default
                kwargs[name] = default
        elif name == "activation" or name.endswith("_activation"):
            if isinstance(value, str) and value in networks.ACTIVATION:
                kwargs[name] = networks.ACTIVATION[value]
            else:
                kwargs[name] = default
    return config_dict.create(**loaded)


def load_policy(checkpoint_step_dir, deterministic: bool = True, network_factory: Callable | None = None,
                observation_size: Any = None):
    """Brax's `ppo.checkpoint.load_policy` without its KeyError: the inference function
    `policy(obs, key) -> (action, extras)` of a checkpoint step directory (batched obs).

    observation_size: the true observation shapes, if known. `ppo.train` saves only the last
    axis of each observation (it records `specs.Array(x.shape[-1:])`), which the networks use
    for nothing but their (unused here) `init`, so the saved value also works."""
    from brax.training import checkpoint as brax_checkpoint
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import networks_vision

    if network_factory is None:
        network_factory = networks_vision.make_ppo_networks_vision
    config = load_config(checkpoint_step_dir, network_factory).to_dict()
    params = brax_checkpoint.load(checkpoint_step_dir)
    network = network_factory(
        observation_size if observation_size is not None else saved_observation_size(config),
        config["action_size"],
        preprocess_observations_fn=running_statistics.normalize if config["normalize_observations"] else (lambda x, y: x),
        **config["network_factory_kwargs"],
    )
    return ppo_networks.make_inference_fn(network)(params, deterministic=deterministic)


def saved_observation_size(config: dict) -> Any:
    """The saved observation size with JSON lists turned back into shape tuples (Brax's
    `get_network` passes the lists on, and the vision networks fail on `(1,) + list`)."""
    def shape(v):
        if isinstance(v, dict) and "shape" in v:  # a specs.Array written by to_json_best_effort
            v = v["shape"]
        return tuple(v) if isinstance(v, (list, tuple)) else v

    size = config["observation_size"]
    if isinstance(size, dict) and "shape" not in size:
        return {k: shape(v) for k, v in size.items()}
    return shape(size)
