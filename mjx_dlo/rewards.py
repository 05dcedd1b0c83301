"""Eq. (2) of the paper as small pure functions (jnp; jit- and vmap-safe, no physics inside).

    R(e) = beta(e) * sum_t r_shape,t + w_est * r_est(e) * g(e) - r_idle(e)

PPO needs step rewards, so the episode-level part (w_est r_est g - r_idle) is spread evenly
over the last `est_fraction` of the steps (paper: 10%), and the shaping terms are rewarded
where they happen. Every coefficient lives in `RewardConfig`.

`mjx_dlo.active` assigns these rewards inside its compiled training step.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    w_est: float = 1.0
    """Weight of the gated estimation reward."""
    est_sharpness: float = 5.0
    """r_est = exp(-sharpness |phi_pred - phi_true|) (paper: 5)."""
    gate_low: float = 0.005
    """Midpoint displacement [m] at or below which the deformation counts as negligible
    (g = 0): 5 mm, a few times a tracker's noise."""
    gate_high: float = 0.05
    """Midpoint displacement [m] at which the gate reaches 1 (a third of the scripted
    modes' 0.15 m drag)."""
    idle_threshold: float = 0.01
    """g below this is 'g ~ 0': the idle penalty applies."""
    idle_penalty: float = 0.5
    """r_idle when idle: half the largest estimation reward, so that touching the cable
    always beats standing still."""
    w_approach: float = 1.0
    """Approach shaping per metre of progress towards the cable (potential-based:
    r_t = w (d_{t-1} - d_t), which leaves the optimal policy unchanged, Ng et al. 1999)."""
    w_grasp: float = 0.02
    """Grasp shaping per step with the gripper closed within `grasp_radius` of the cable."""
    grasp_radius: float = 0.02
    """TCP-to-nearest-node distance [m] that counts as at the cable."""
    anneal_start: int = 2000
    anneal_end: int = 5000
    """Episodes between which the shaping weight beta falls linearly from 1 to 0 (paper)."""
    est_fraction: float = 0.1
    """Fraction of the final steps over which the episode-level reward is spread (paper)."""

    def __post_init__(self):
        if not 0 <= self.gate_low < self.gate_high:
            raise ValueError("need 0 <= gate_low < gate_high")
        if not 0 <= self.anneal_start <= self.anneal_end:
            raise ValueError("need 0 <= anneal_start <= anneal_end")
        if not 0 < self.est_fraction <= 1:
            raise ValueError("est_fraction must lie in (0, 1]")


def estimation_reward(phi_pred, phi_true, sharpness: float = 5.0):
    """r_est = exp(-sharpness |phi_pred - phi_true|), in (0, 1]."""
    return jnp.exp(-sharpness * jnp.abs(phi_pred - phi_true))


def gate(midpoint_displacement, low: float, high: float):
    """g in [0, 1]: 0 up to `low`, rising smoothly (C1 smoothstep) to 1 at `high`."""
    s = jnp.clip((midpoint_displacement - low) / (high - low), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def idle_penalty(g, threshold: float, penalty: float):
    """r_idle: `penalty` when the gate is ~0 (the cable was barely moved), else 0."""
    return jnp.where(g < threshold, penalty, 0.0)


def shaping_weight(episode, start: int, end: int):
    """beta(e): 1 before `start`, linear to 0 at `end`, 0 after."""
    if end == start:
        return jnp.where(episode < start, 1.0, 0.0)
    return jnp.clip((end - episode) / (end - start), 0.0, 1.0)


def approach_shaping(distance, weight: float):
    """Per-step progress towards the cable: weight (d_{t-1} - d_t), (T,) from distances (T+1,)."""
    return weight * (distance[:-1] - distance[1:])


def grasp_shaping(opening, distance, weight: float, radius: float):
    """Per step: weight x how closed the gripper is (1 - opening), while at the cable."""
    return weight * (1.0 - opening) * (distance < radius)


def spread_over_end(total, steps: int, fraction: float):
    """(steps,) with `total` shared evenly by the last ceil(fraction * steps) steps."""
    n = max(1, math.ceil(fraction * steps))
    return jnp.where(jnp.arange(steps) >= steps - n, total / n, 0.0)


def nearest_node_distance(tcp, nodes):
    """Distance [m] from the TCP (..., 3) to the nearest cable node (..., N, 3)."""
    return jnp.min(jnp.linalg.norm(nodes - tcp[..., None, :], axis=-1), axis=-1)


def midpoint_displacement(nodes):
    """Largest distance [m] the cable's midpoint node moves from where it starts; nodes
    (..., T+1, N, 3) along the cable."""
    midpoint = nodes[..., nodes.shape[-2] // 2, :]
    return jnp.max(jnp.linalg.norm(midpoint - midpoint[..., :1, :], axis=-1), axis=-1)


def episode_rewards(tcp, nodes, opening, phi_pred, phi_true, episode, cfg: RewardConfig = RewardConfig()):
    """Step rewards (T,) of one episode and its parts, for T transitions.

    tcp (T+1, 3) and nodes (T+1, N, 3) [m] and opening (T+1,) at the T+1 recorded steps
    (t = 0 included); phi_pred the estimator's output at the episode's end; episode the
    global episode count (for the annealing).
    """
    steps = tcp.shape[0] - 1
    distance = nearest_node_distance(tcp, nodes)
    displacement = midpoint_displacement(nodes)
    g = gate(displacement, cfg.gate_low, cfg.gate_high)
    r_est = estimation_reward(phi_pred, phi_true, cfg.est_sharpness)
    r_idle = idle_penalty(g, cfg.idle_threshold, cfg.idle_penalty)
    beta = shaping_weight(episode, cfg.anneal_start, cfg.anneal_end)
    shape = approach_shaping(distance, cfg.w_approach) + grasp_shaping(
        opening[1:], distance[1:], cfg.w_grasp, cfg.grasp_radius)
    final = spread_over_end(cfg.w_est * r_est * g - r_idle, steps, cfg.est_fraction)
    parts = {"shape": jnp.sum(shape), "beta": beta, "gate": g, "r_est": r_est, "idle": r_idle,
             "midpoint_displacement": displacement}
    return beta * shape + final, parts


def batched_episode_rewards(tcp, nodes, opening, phi_pred, phi_true, episode, cfg: RewardConfig = RewardConfig()):
    """episode_rewards over a batch of episodes (leading axis), one episode count for all."""
    one = lambda *a: episode_rewards(*a, episode, cfg)  # noqa: E731
    return jax.vmap(one)(tcp, nodes, opening, phi_pred, phi_true)
