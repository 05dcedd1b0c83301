"""Pieces of active perception (issue 4) that exist so far: the terms of eq. (2) as pure
functions, the trajectory-aware estimator and the dual-stream Brax PPO networks."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_dlo import rewards
from mjx_dlo.rewards import RewardConfig


def test_estimation_reward_is_exp_minus_5_abs_error():
    assert float(rewards.estimation_reward(0.3, 0.3)) == 1.0
    assert float(rewards.estimation_reward(0.5, 0.3)) == pytest.approx(math.exp(-1.0))
    assert float(rewards.estimation_reward(0.1, 0.3)) == pytest.approx(math.exp(-1.0))


def test_gate_is_zero_for_negligible_deformation_and_one_when_moved():
    d = jnp.array([0.0, 0.005, 0.0275, 0.05, 0.2])
    g = rewards.gate(d, 0.005, 0.05)
    np.testing.assert_allclose(g, [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-6)
    fine = rewards.gate(jnp.linspace(0, 0.1, 200), 0.005, 0.05)
    assert bool((jnp.diff(fine) >= 0).all())
    assert float(rewards.idle_penalty(g[0], 0.01, 0.5)) == 0.5 and float(rewards.idle_penalty(g[2], 0.01, 0.5)) == 0


def test_shaping_anneals_linearly_between_2000_and_5000_episodes():
    e = jnp.array([0, 2000, 3500, 5000, 9000])
    np.testing.assert_allclose(rewards.shaping_weight(e, 2000, 5000), [1, 1, 0.5, 0, 0])


def test_approach_shaping_telescopes_and_grasp_needs_the_cable():
    d = jnp.array([0.3, 0.2, 0.25, 0.05])
    assert float(rewards.approach_shaping(d, 2.0).sum()) == pytest.approx(2.0 * (0.3 - 0.05))
    opening = jnp.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(rewards.grasp_shaping(opening, jnp.array([0.01, 0.01, 0.5]), 0.1, 0.02), [0, 0.1, 0])


def test_the_estimation_reward_is_spread_over_the_last_tenth():
    r = rewards.spread_over_end(2.0, 80, 0.1)
    assert float(r.sum()) == pytest.approx(2.0)
    assert bool((r[:72] == 0).all()) and bool((r[72:] == 0.25).all())


def _episode(moved: float, steps: int = 80):
    """A TCP that descends onto the midpoint and closes, and a cable whose midpoint moves."""
    t = jnp.linspace(0.0, 1.0, steps + 1)
    nodes = jnp.stack([jnp.zeros(25), jnp.linspace(-0.48, 0.48, 25), jnp.zeros(25)], -1)
    nodes = jnp.broadcast_to(nodes, (steps + 1, 25, 3)).at[:, 12, 0].add(moved * t)
    tcp = jnp.stack([moved * t, jnp.zeros_like(t), 0.1 * (1 - t)], -1)
    opening = jnp.where(t > 0.5, 0.0, 1.0)
    return tcp, nodes, opening


def test_episode_reward_follows_eq_2():
    cfg = RewardConfig()
    tcp, nodes, opening = _episode(moved=0.1)
    r, parts = rewards.episode_rewards(tcp, nodes, opening, 0.42, 0.40, 10_000, cfg)
    assert r.shape == (80,) and float(parts["beta"]) == 0.0 and float(parts["gate"]) == 1.0
    # After annealing only the gated estimation reward is left, in the last 8 steps.
    assert float(r.sum()) == pytest.approx(math.exp(-5 * 0.02), rel=1e-5)
    assert bool((r[:72] == 0).all())
    early, parts = rewards.episode_rewards(tcp, nodes, opening, 0.42, 0.40, 0, cfg)
    assert float(early.sum()) == pytest.approx(float(parts["shape"]) + math.exp(-0.1), rel=1e-5)
    # A cable left alone: no estimation reward however good the guess, and the idle penalty.
    still, parts = rewards.episode_rewards(*_episode(moved=0.0), 0.40, 0.40, 10_000, cfg)
    assert float(parts["gate"]) == 0.0 and float(still.sum()) == pytest.approx(-cfg.idle_penalty)
    batch = [jnp.stack([a, b]) for a, b in zip(_episode(0.1), _episode(0.0), strict=True)]
    rb, _ = jax.jit(rewards.batched_episode_rewards, static_argnums=6)(
        *batch, jnp.array([0.42, 0.40]), jnp.array([0.40, 0.40]), 10_000, cfg)
    np.testing.assert_allclose(rb[0], r, rtol=1e-6)
    np.testing.assert_allclose(rb[1], still, rtol=1e-6)


def test_trajectory_estimator_reads_101_d_sequences_and_honours_the_mask():
    from models.trajectory import TrajectoryEstimator

    model = TrajectoryEstimator()
    x = jax.random.normal(jax.random.key(0), (2, 81, 101))
    variables = model.init(jax.random.key(1), x)
    phi = model.apply(variables, x)
    assert phi.shape == (2,) and bool(((phi > 0) & (phi < 1)).all())
    mask = jnp.arange(81)[None, :].repeat(2, 0) < 60
    changed = x.at[:, 60:].set(100.0)
    np.testing.assert_allclose(model.apply(variables, x, mask), model.apply(variables, changed, mask), rtol=1e-5)


def test_dual_stream_networks_plug_into_brax_ppo():
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks

    from models.policy import make_ppo_networks

    nets = make_ppo_networks()
    key = jax.random.key(0)
    params = (running_statistics.init_state(specs.Array((97,), jnp.float32)),
              nets.policy_network.init(key), nets.value_network.init(key))
    obs = jax.random.normal(key, (5, 97))
    assert nets.value_network.apply(params[0], params[2], obs).shape == (5,)
    action, extra = ppo_networks.make_inference_fn(nets)(params)(obs, key)
    assert action.shape == (5, 4) and bool((jnp.abs(action) <= 1).all()) and "log_prob" in extra
    mode, _ = ppo_networks.make_inference_fn(nets)(params, deterministic=True)(obs, key)
    assert mode.shape == (5, 4)
    # The deformation stream reads nodes in order along the cable: reversing them matters.
    flipped = obs.at[:, 22:].set(obs[:, 22:].reshape(5, 25, 3)[:, ::-1].reshape(5, 75))
    logits = nets.policy_network.apply(params[0], params[1], obs)
    assert not np.allclose(logits, nets.policy_network.apply(params[0], params[1], flipped))
    with pytest.raises(ValueError, match="22\\+75"):
        make_ppo_networks(obs_size=50)
