"""The dual-stream PPO networks of active perception (paper Sec. II-C), as Brax PPO networks.

The 97-D observation is split by the dataset layout (`mjx_dlo.config`): the first 22 are the
state (joints, TCP, midpoint, gripper, progress), encoded by an MLP; the last 75 are the
deformation, read as a sequence of 25 nodes x 3 displacements along the cable and encoded by
a 1D CNN over the nodes (the cable's shape, wherever it bends). The two codes are fused by an
MLP. The policy head gives the 2 x 4 parameters of Brax's tanh-squashed Gaussian (actions in
[-1, 1], scaled to physical bounds by the environment); the value head, with its own
streams, gives V(s). `make_ppo_networks` returns `brax.training.agents.ppo.networks.PPONetworks`,
so Brax's PPO losses, GAE and inference functions apply unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from brax.training import distribution, networks, types
from brax.training.agents.ppo import networks as ppo_networks

from mjx_dlo.config import ACTION_DIM, FEATURES_DIM, STATE_DIM


class DualStream(nn.Module):
    """obs (..., 22 + 75) -> (..., outputs)."""

    outputs: int
    state_layers: Sequence[int] = (128, 128)
    node_channels: Sequence[int] = (32, 64)
    fused_layers: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        state, deformation = obs[..., :STATE_DIM], obs[..., STATE_DIM:STATE_DIM + FEATURES_DIM]
        s = state
        for width in self.state_layers:
            s = nn.swish(nn.Dense(width)(s))
        d = deformation.reshape(*deformation.shape[:-1], FEATURES_DIM // 3, 3)  # nodes along the cable
        for width in self.node_channels:
            d = nn.swish(nn.Conv(width, (3,), padding="SAME")(d))
        d = jnp.concatenate([d.mean(axis=-2), d.max(axis=-2)], axis=-1)
        x = jnp.concatenate([s, d], axis=-1)
        for width in self.fused_layers:
            x = nn.swish(nn.Dense(width)(x))
        return nn.Dense(self.outputs, kernel_init=nn.initializers.lecun_uniform())(x)


def _feed_forward(module: nn.Module, obs_size: int,
                  preprocess: types.PreprocessObservationFn) -> networks.FeedForwardNetwork:
    def init(key):
        return module.init(key, jnp.zeros((1, obs_size)))

    def apply(processor_params, params, obs):
        return module.apply(params, preprocess(obs, processor_params))

    return networks.FeedForwardNetwork(init=init, apply=apply)


def make_ppo_networks(obs_size: int = STATE_DIM + FEATURES_DIM, action_size: int = ACTION_DIM,
                      preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,
                      ) -> ppo_networks.PPONetworks:
    """Brax PPONetworks with dual-stream policy and value networks."""
    if obs_size != STATE_DIM + FEATURES_DIM:
        raise ValueError(f"the dual-stream networks read the {STATE_DIM}+{FEATURES_DIM}-D observation, not {obs_size}")
    action_dist = distribution.NormalTanhDistribution(event_size=action_size)
    policy = _feed_forward(DualStream(outputs=action_dist.param_size), obs_size, preprocess_observations_fn)
    value = _feed_forward(_Value(), obs_size, preprocess_observations_fn)
    return ppo_networks.PPONetworks(policy_network=policy, value_network=value,
                                    parametric_action_distribution=action_dist)


class _Value(nn.Module):
    @nn.compact
    def __call__(self, obs):
        return DualStream(outputs=1)(obs)[..., 0]
