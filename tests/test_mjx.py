"""MJX against MuJoCo's C engine on the same model and inputs, and MJX's reproducibility.

MJX's JAX implementation runs the full scene at about 200 env-steps/s on a 2-core CPU (XLA's
classic emitters, mjx_dlo._xla), so these tests use a 0.8 s probe (conftest.MJX_PROBE) with the
same phases: descend, close, lift, drag. The full 8 s modes are tested in C (test_physics.py)
and on the GPU (bench).
"""

from __future__ import annotations

import numpy as np
import pytest

from mjx_dlo import metrics
from mjx_dlo.native import NativeSimulator

from conftest import E_HI, E_LO, MJX_PROBE


def test_mjx_matches_c_mujoco(mjx_short, short_plan):
    sim, out = mjx_short
    native = NativeSimulator(probe=MJX_PROBE)
    assert np.isfinite(out["features"]).all()
    for b, stiffness in enumerate((E_LO, E_HI)):
        ref = native.episode(stiffness, **short_plan)
        mean, largest = metrics.trajectory_distance(out["features"][b], ref["features"])
        # float32 MJX vs float64 C, and MJX's own collision code: sub-millimetre.
        assert largest < 1e-3, (stiffness, mean, largest)
        assert np.abs(out["state"][b] - ref["state"]).max() < 0.02  # joints [rad], velocities, TCP
    # The two stiffnesses differ by far more than the two engines do.
    assert metrics.trajectory_distance(out["features"][0], out["features"][1])[1] > 2e-3


def test_mjx_repeat_is_identical(mjx_short, short_plan):
    """The same compiled step on the same inputs gives the same bits. Repeated over the first
    three records (the descent onto the cable, 49 rod-table contacts throughout, and the
    fingers' first closing)."""
    sim, out = mjx_short
    part = {**short_plan, "actions": short_plan["actions"][:3]}
    again = sim.rollout(np.array([E_LO, E_HI]), **part)
    assert np.array_equal(again["features"], out["features"][:, :3])
    assert np.array_equal(again["state"], out["state"][:, :3])


@pytest.mark.slow  # a batch of one is a second compile (~40 s on 2 cores): in make test-all
def test_mjx_batch_size_invariance(mjx_short, short_plan):
    """An episode alone and in a batch agree closely, not to the bit, with impl="jax":
    vmapped, MJX's solver loop runs until the slowest episode of the batch converges, so an
    episode's iteration count depends on its batch-mates (measured on the 0.8 s probe:
    0.23 mm at most, against 11.6 mm between E = 1e4 and 1e6; alone, 0.11 mm from the C engine).
    A batch of one at E = 1e6 is where MJX 3.17's own solver blew up (mjx_dlo._mjx_fix)."""
    sim, out = mjx_short
    alone = sim.rollout(np.array([E_HI]), **short_plan)
    assert np.abs(alone["features"][0] - out["features"][1]).max() < 5e-4


def test_a_plan_per_episode_is_the_shared_plan_when_equal(mjx_short, short_plan):
    """The probe-design engine gives each episode its own plan (`Simulator.rollout` with
    batched plans, `init_each`); with equal plans it is the shared-plan rollout."""
    sim, out = mjx_short
    part = {**short_plan, "actions": short_plan["actions"][:3]}
    each = {k: np.stack([np.asarray(v)] * 2) for k, v in part.items()}
    got = sim.rollout(np.array([E_LO, E_HI]), **each)
    np.testing.assert_allclose(got["features"], out["features"][:, :3], atol=1e-6)
    np.testing.assert_allclose(got["state"], out["state"][:, :3], atol=1e-5)
