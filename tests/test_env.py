"""The Brax environment `mjx_dlo_active_probe`: its fixed observation/action contract."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHORT_PROBE

import mjx_dlo  # noqa: F401  (registers the environment)
from mjx_dlo import env as active
from mjx_dlo.config import E_MAX, E_MIN


@pytest.fixture(scope="module")
def probe_env():
    from brax import envs

    return envs.get_environment("mjx_dlo_active_probe", impl="jax", probe=SHORT_PROBE)


def test_registered_and_the_contract_holds(probe_env):
    assert isinstance(probe_env, active.ActiveProbe)
    assert (probe_env.observation_size, probe_env.action_size, probe_env.backend) == (97, 4, "mjx")
    # Shapes by tracing only (no compile): reset and step keep the contract.
    state = jax.eval_shape(probe_env.reset, jax.random.key(0))
    assert state.obs.shape == (97,) and state.reward.shape == () and state.done.shape == ()
    assert state.info["nodes0"].shape == (25, 3) and state.info["nodes"].shape == (25, 3)
    stepped = jax.eval_shape(probe_env.step, state, jax.ShapeDtypeStruct((4,), jnp.float32))
    assert jax.tree.structure(stepped) == jax.tree.structure(state)
    assert stepped.obs.shape == (97,)


def test_action_bounds():
    np.testing.assert_allclose(active.physical_action(jnp.array([-1.0, 1.0, -0.5, 0.0])), [0.0, 0.02, -0.01, 0.0])
    np.testing.assert_allclose(active.physical_action(jnp.array([3.0, -7.0, 0.0, 2.0])), [1.0, -0.02, 0.0, 0.02])


def test_demonstration_is_mode_2_in_policy_units(probe_env):
    """Behaviour cloning's targets: mapped back through the action contract they are Mode 2's
    scripted actions, and the environment starts where Mode 2 starts."""
    from mjx_dlo import probes

    plan = probes.plan(2, probe=SHORT_PROBE)
    demo = probe_env.demonstration()
    assert demo.shape == (SHORT_PROBE.steps - 1, 4) and np.abs(demo).max() <= 1.0
    back = np.asarray(jax.vmap(active.physical_action)(jnp.asarray(demo)))
    np.testing.assert_allclose(back, plan["actions"][:-1], atol=1e-6)
    np.testing.assert_allclose(probe_env.spec["episode_steps"], SHORT_PROBE.steps - 1)
    np.testing.assert_allclose(np.asarray(probe_env._tcp0), plan["tcp0"])
    with pytest.raises(ValueError, match="action bound"):
        active.policy_action(np.array([[1.0, 0.0, 0.03, 0.0]]))


@pytest.mark.slow
def test_an_episode_runs_and_ends(probe_env):
    """Compiles reset and step (minutes on a CPU): the stiffness is drawn per episode, the
    t = 0 deformation is zero, a descent moves the TCP down, done comes at the last action."""
    reset, step = jax.jit(probe_env.reset), jax.jit(probe_env.step)
    state = reset(jax.random.key(3))
    phi = float(state.info["phi"])
    assert E_MIN <= 10 ** (4 + 2 * phi) <= E_MAX
    assert float(jnp.abs(state.obs[22:]).max()) == 0.0
    z0 = float(state.info["tcp"][2])
    steps = SHORT_PROBE.steps - 1
    for k in range(steps):
        state = step(state, jnp.array([-1.0, 0.0, 0.0, -0.25]))
        assert float(state.done) == (1.0 if k == steps - 1 else 0.0)
    assert bool(jnp.isfinite(state.obs).all())
    assert float(state.info["tcp"][2]) < z0 - 0.02
    assert float(reset(jax.random.key(4)).info["phi"]) != phi
