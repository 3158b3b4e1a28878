"""diwbench.control.brax_compat: each fix is needed on this jax/brax (the bug condition) and works."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.control import brax_compat

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# (a) jax.device_put_replicated -------------------------------------------------------------


def test_jax_lacks_device_put_replicated_that_brax_ppo_calls():
    """The bug condition: brax's PPO calls jax.device_put_replicated, which this jax removed."""
    import inspect

    from brax.training.agents.ppo import train as ppo_train

    assert "jax.device_put_replicated" in inspect.getsource(ppo_train.train)
    own = vars(jax).get("device_put_replicated")
    if own is not None:  # someone defined it: only our own patch is expected here
        assert getattr(own, "_diwbench_brax_compat", False), "jax has device_put_replicated again: drop fix (a)"
        # jax itself still marks it removed (a deprecation entry with no function behind it)
        assert jax._deprecations["device_put_replicated"][1] is None
    else:
        assert brax_compat.needs_device_put_replicated()
        with pytest.raises(AttributeError):
            jax.device_put_replicated  # noqa: B018


def test_device_put_replicated_semantics_one_device():
    x = {"a": jnp.arange(6.0).reshape(2, 3), "b": np.int32(7)}
    devs = jax.local_devices()[:1]
    y = brax_compat.device_put_replicated(x, devs)
    assert y["a"].shape == (1, 2, 3) and y["b"].shape == (1,)
    np.testing.assert_array_equal(np.asarray(y["a"][0]), np.asarray(x["a"]))
    assert y["b"].dtype == jnp.int32
    assert {d for d in y["a"].devices()} == set(devs)
    # pmap takes it as a replicated argument
    out = jax.pmap(lambda t: t["a"].sum() + t["b"])(y)
    assert float(out[0]) == 15.0 + 7.0
    with pytest.raises(ValueError, match="devices"):
        brax_compat.device_put_replicated(x, [])


def test_apply_is_idempotent_and_defines_the_function():
    brax_compat.apply()
    first = jax.device_put_replicated
    assert brax_compat.apply() is False  # second call: nothing to do
    assert jax.device_put_replicated is first
    assert not brax_compat.needs_device_put_replicated()


@pytest.mark.slow
def test_device_put_replicated_two_devices_in_pmap():
    """Over two (forced host) devices: one slice per device, and brax's own helper works."""
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        from diwbench.control import brax_compat
        assert jax.local_device_count() == 2, jax.devices()
        brax_compat.apply()
        from brax.training import pmap as brax_pmap
        devs = jax.local_devices()
        y = jax.device_put_replicated({"w": jnp.arange(3.0)}, devs)
        assert y["w"].shape == (2, 3)
        assert [s.device for s in y["w"].addressable_shards] == devs
        out = jax.pmap(lambda t: jax.lax.psum(t["w"].sum(), "i"), axis_name="i")(y)
        np.testing.assert_allclose(np.asarray(out), [6.0, 6.0])
        z = brax_pmap.bcast_local_devices(jnp.ones(2), 2)
        assert z.shape == (2, 2)
        brax_pmap.assert_is_replicated(y)
        print("OK")
    """)
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=2"]).strip()}
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-3000:]


# (b) loading PPO checkpoints of vision networks --------------------------------------------


def _tiny_vision_factory():
    from brax.training.agents.ppo import networks_vision

    return functools.partial(
        networks_vision.make_ppo_networks_vision,
        policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,),
        cnn_output_channels=(4,), cnn_kernel_size=(4,), cnn_stride=(4,),
        cnn_padding="valid", cnn_global_pool="none",
    )


@pytest.fixture(scope="module")
def saved_checkpoint(tmp_path_factory):
    """A checkpoint written the way ppo.train writes it (brax checkpoint.save + network_config,
    with the observation size ppo.train records: specs of the last axis only)."""
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import checkpoint

    obs = {"pixels/view": (16, 16, 3)}
    factory = _tiny_vision_factory()
    net = factory(obs, 2)
    params = (
        running_statistics.init_state({}),
        net.policy_network.init(jax.random.PRNGKey(0)),
        net.value_network.init(jax.random.PRNGKey(1)),
    )
    recorded = {"pixels/view": specs.Array((3,), jnp.dtype("float32"))}
    cfg = checkpoint.network_config(observation_size=recorded, action_size=2, normalize_observations=False,
                                    network_factory=factory)
    root = tmp_path_factory.mktemp("ckpt")
    checkpoint.save(str(root), 64, params, cfg)
    return str(root / f"{64:012d}"), net, params, factory


def test_brax_load_policy_raises_keyerror_none(saved_checkpoint):
    """The bug condition: a null kernel initializer in the saved config is looked up by name."""
    import json

    from brax.training.agents.ppo import checkpoint

    step_dir, _, _, factory = saved_checkpoint
    with open(os.path.join(step_dir, "ppo_network_config.json")) as f:
        saved = json.load(f)["network_factory_kwargs"]
    assert saved["mean_kernel_init_fn"] is None
    with pytest.raises(KeyError) as err:
        checkpoint.load_policy(step_dir, network_factory=factory)
    assert err.value.args == (None,)


def test_compat_load_policy_gives_the_trained_actions(saved_checkpoint):
    from brax.training.agents.ppo import networks as ppo_networks

    step_dir, net, params, _ = saved_checkpoint
    obs = {"pixels/view": jax.random.uniform(jax.random.PRNGKey(3), (5, 16, 16, 3))}
    key = jax.random.PRNGKey(0)
    expected, _ = ppo_networks.make_inference_fn(net)(params, deterministic=True)(obs, key)
    # default factory: the config alone rebuilds the network
    loaded = brax_compat.load_policy(step_dir, deterministic=True)
    got, _ = loaded(obs, key)
    np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(np.asarray(got)) <= 1.0)
    cfg = brax_compat.load_config(step_dir).to_dict()
    assert cfg["network_factory_kwargs"]["mean_kernel_init_fn"] is None
    assert brax_compat.saved_observation_size(cfg) == {"pixels/view": (3,)}
    with pytest.raises(ValueError, match="ppo_network_config.json"):
        brax_compat.load_config(os.path.dirname(step_dir))
