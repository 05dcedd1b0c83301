"""PPO's update on whole episodes, with a mask: Brax's GAE and action distribution, the
clipped surrogate and value losses as in Brax's `compute_ppo_loss`, but over shuffled
transitions of precomputed advantages (the paper's minibatches of 64 transitions are
shorter than an episode) and weighted, so that a failed episode contributes nothing.

Written for one device of a data-parallel step: sums are `psum`med over `axis` (a named
mesh axis under `shard_map`), so every device takes the same step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from brax.training.agents.ppo import losses as brax_losses
from brax.training.agents.ppo import networks as ppo_networks


@dataclasses.dataclass(frozen=True)
class Batch:
    """Episodes (E, T) of one update: observations (E, T + 1, obs), raw (pre-tanh) actions and
    their behaviour log-probabilities (E, T, ...), rewards (E, T), weights (E,) 1 valid 0 not."""

    obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    weight: jax.Array


def advantages(network: ppo_networks.PPONetworks, params, normaliser, batch: Batch, gamma: float, lam: float):
    """GAE(lambda) advantages and value targets (E, T) under the current value function; the episode
    ends (terminates) at its last step, which the progress input makes Markov."""
    values = network.value_network.apply(normaliser, params.value, batch.obs)  # (E, T + 1)
    steps = batch.reward.shape[1]
    termination = jnp.zeros_like(batch.reward).at[:, -1].set(1.0)
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  brax works time-major
    vs, _ = brax_losses.compute_gae(truncation=jnp.zeros((steps, batch.reward.shape[0])), termination=tm(termination),
                                    rewards=tm(batch.reward), values=tm(values[:, :-1]),
                                    bootstrap_value=values[:, -1], lambda_=lam, discount=gamma)
    # Brax returns the lambda-returns vs and, as its advantage, r + gamma vs' - V; GAE's
    # advantage (Schulman et al. 2016, and the PPO paper's) is vs - V.
    return tm(vs) - values[:, :-1], tm(vs)


def loss(params, network: ppo_networks.PPONetworks, normaliser, obs, raw_action, log_prob, advantage, target, weight,
         key, clip: float, entropy_cost: float, value_cost: float, axis: str):
    """Weighted clipped-surrogate PPO loss over a minibatch of transitions (n,), summed over the
    devices of `axis` (each device's share divided by the total weight)."""
    dist = network.parametric_action_distribution
    total = jnp.maximum(jax.lax.psum(jnp.sum(weight), axis), 1.0)
    mean = lambda x: jax.lax.psum(jnp.sum(weight * x), axis) / total  # noqa: E731
    # Advantages normalised per minibatch (as Stable-Baselines3 and Brax do), over all devices.
    a_mean = mean(advantage)
    a_std = jnp.sqrt(jnp.maximum(mean((advantage - a_mean) ** 2), 0.0))
    advantage = (advantage - a_mean) / (a_std + 1e-8)
    logits = network.policy_network.apply(normaliser, params.policy, obs)
    log_ratio = dist.log_prob(logits, raw_action) - log_prob
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1 - clip, 1 + clip) * advantage)
    value = network.value_network.apply(normaliser, params.value, obs)
    entropy = dist.entropy(logits, key)
    local = lambda x: jnp.sum(weight * x) / total  # noqa: E731  this device's share of the mean
    policy_loss, value_loss, entropy_mean = -local(surrogate), local((target - value) ** 2), local(entropy)
    metrics = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy_mean,
               "clip_fraction": local((jnp.abs(ratio - 1) > clip).astype(jnp.float32)),
               # From the log ratio: a transition the policy has moved far from has a ratio that
               # underflows to 0, whose log (-inf) made the mean inf (phase 3's first update, H200).
               "approx_kl": local(ratio - 1 - log_ratio)}
    return policy_loss + value_cost * value_loss - entropy_cost * entropy_mean, metrics


def update(params, opt_state, optimizer: optax.GradientTransformation, network, normaliser, batch: Batch, key, *,
           epochs: int, minibatch: int, gamma: float, lam: float, clip: float, entropy_cost: float,
           value_cost: float, axis: str):
    """One PPO update: `epochs` passes over the batch's transitions in shuffled minibatches of
    `minibatch` (per device). Returns params, optimiser state and metrics averaged over steps."""
    adv, target = advantages(network, params, normaliser, batch, gamma, lam)
    episodes, steps = batch.reward.shape
    flat = {"obs": batch.obs[:, :-1].reshape(episodes * steps, -1),
            "raw_action": batch.raw_action.reshape(episodes * steps, -1), "log_prob": batch.log_prob.reshape(-1),
            "advantage": adv.reshape(-1), "target": target.reshape(-1),
            "weight": jnp.repeat(batch.weight, steps)}
    n = episodes * steps
    if n % minibatch:
        raise ValueError(f"{n} transitions per device do not split into minibatches of {minibatch}")
    per_epoch = n // minibatch

    def sgd_step(carry, mb):
        params, opt_state, key = carry
        key, k = jax.random.split(key)
        grad, metrics = jax.grad(loss, has_aux=True)(
            params, network, normaliser, mb["obs"], mb["raw_action"], mb["log_prob"], mb["advantage"], mb["target"],
            mb["weight"], k, clip, entropy_cost, value_cost, axis)
        grad = jax.lax.psum(grad, axis)
        metrics = jax.lax.psum(metrics, axis)
        updates, opt_state = optimizer.update(grad, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, key), metrics

    def epoch(carry, _):
        params, opt_state, key = carry
        key, k = jax.random.split(key)
        order = jax.random.permutation(k, n)
        shuffled = jax.tree.map(lambda x: x[order].reshape(per_epoch, minibatch, *x.shape[1:]), flat)
        return jax.lax.scan(sgd_step, (params, opt_state, key), shuffled)

    (params, opt_state, _), metrics = jax.lax.scan(epoch, (params, opt_state, key), None, length=epochs)
    return params, opt_state, jax.tree.map(jnp.mean, metrics)
