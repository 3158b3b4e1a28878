"""The vectorised MJX scan helpers (diwbench.sim.mjx_compat) equal the ones they replace."""

import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import scan

from diwbench.sim import (
    mjx_compat,
    mjx_step,  # importing it installs the helpers
)
from diwbench.sim.config import SimConfig
from diwbench.sim.scene import build_model

EVERY_JOINT = """
<mujoco>
  <worldbody>
    <body name="a"><freejoint/><geom size="0.1"/></body>
    <body name="b" pos="1 0 0">
      <joint type="hinge"/><joint type="slide" axis="0 0 1"/><geom size="0.1"/>
      <body name="c" pos="0 1 0"><joint type="ball"/><geom size="0.1"/></body>
    </body>
    <body name="d" pos="0 0 2"><geom size="0.1"/></body>
    <body name="e" pos="2 0 0"><freejoint/><geom size="0.1"/></body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("scene", ["every-joint-type", "particle-pool", "no-joints"])
def test_vectorised_helpers_equal_the_originals(scene):
    if scene == "every-joint-type":
        m = mujoco.MjModel.from_xml_string(EVERY_JOINT)
        assert sorted(set(m.jnt_type.tolist())) == [0, 1, 2, 3]  # free, ball, slide, hinge
    elif scene == "particle-pool":
        m = build_model(SimConfig(pool_size=16, bed_size_mm=4.0, bed_cells=64))
    else:
        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1' type='sphere'/></worldbody></mujoco>")
    mx = mjx.put_model(m)
    original_bodyid, original_jointid = scan._diwbench_original
    for new, old in ((mjx_compat.q_bodyid, original_bodyid), (mjx_compat.q_jointid, original_jointid)):
        a, b = new(mx), old(mx)
        assert a.dtype == b.dtype and a.shape == b.shape == (m.nq,)
        np.testing.assert_array_equal(a, b)


def test_apply_is_installed_once_and_idempotent():
    assert mjx_step.mjx_compat is mjx_compat
    assert scan._q_bodyid is mjx_compat.q_bodyid and scan._q_jointid is mjx_compat.q_jointid
    original = scan._diwbench_original
    assert mjx_compat.apply() is True
    assert scan._diwbench_original is original  # not wrapped twice
    assert original[0] is not mjx_compat.q_bodyid


@pytest.mark.slow
def test_the_traced_step_is_the_same_program_with_and_without_the_helpers(monkeypatch):
    import jax
    import jax.numpy as jnp

    from diwbench.sim.simulator import Simulator

    sim = Simulator(SimConfig(pool_size=16, bed_size_mm=4.0, bed_cells=64))
    z = sim.config.print_height_mm
    st = jax.jit(sim.init)(jax.random.PRNGKey(0), jnp.array([2.0, 2.0, z]))

    def program():
        return jax.jit(lambda s: sim.substep(s, jnp.array([2.1, 2.0, z]), 0.3, 0.02)).lower(st).as_text(debug_info=False)

    patched = program()
    monkeypatch.setattr(scan, "_q_bodyid", scan._diwbench_original[0])
    monkeypatch.setattr(scan, "_q_jointid", scan._diwbench_original[1])
    assert program() == patched
