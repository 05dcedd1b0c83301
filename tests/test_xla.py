"""XLA:CPU's classic emitters (mjx_dlo._xla): chosen only where the option is known, and the
controller's kinematics the same as under XLA's default emitters. MJX's step compiled with them
is compared with the C engine in test_mjx.py and test_mjx_solver.py."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo import _xla, controller, probes


def test_the_option_is_given_only_for_checked_jaxlib_releases():
    assert _xla.classic_emitter_options("0.10.2") == {"xla_cpu_use_fusion_emitters": False}
    assert _xla.classic_emitter_options("0.10.0") == {"xla_cpu_use_fusion_emitters": False}
    # A release where the option was not checked could reject it: none, as without jaxlib.
    for version in ("0.11.2", "0.4.38", "1.0.0", "dev", "", None):
        assert _xla.classic_emitter_options(version) == {}


def test_the_controller_is_the_same_under_both_emitters():
    """The C engine's controller (classic emitters, where known) against the same function
    under XLA's default emitters, over commands from a scripted plan's start posture: the
    solve's joints and the TCP it reaches agree to float32 rounding."""
    kin = controller.arm_kinematics()
    command = functools.partial(controller.command, kin)
    classic, default = _xla.classic_jit(command), jax.jit(command)
    plan = probes.plan(3)
    tcp, q = jnp.asarray(plan["tcp0"], jnp.float32), jnp.asarray(plan["q0"], jnp.float32)
    actions = jax.random.uniform(jax.random.key(0), (12, 4), minval=-0.02, maxval=0.02)
    for action in actions:
        a, b = classic(tcp, q, action), default(tcp, q, action)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-6)
        tcp, q = a[0], a[1]
    # The solve did move the arm: the commands were not all no-ops.
    assert np.abs(np.asarray(q) - plan["q0"]).max() > 1e-2
    np.testing.assert_allclose(np.asarray(kin.tcp_pose(q)[0]), np.asarray(tcp), atol=2e-3)
