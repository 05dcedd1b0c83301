"""The estimator's replay buffer: a fixed-capacity ring of episodes kept on the device.

Pure functions over a `Buffer` pytree, so that inserting and sampling happen inside the
compiled training step. Under data parallelism every device holds its own shard (capacity /
devices episodes) and its own insertion counters; `next` and `size` have shape (1,) per shard.
An episode that failed (non-finite physics) is stored as zeros with `valid` False: the buffer
never holds a NaN, and sampled invalid rows get zero weight.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    trajectory: jax.Array  # (C, T, D) the estimator's input, unnormalised
    phi: jax.Array  # (C,) true phi (eq. 1)
    valid: jax.Array  # (C,) bool
    next: jax.Array  # (1,) int32 slot of the next insertion
    size: jax.Array  # (1,) int32 filled slots (<= C)

    @property
    def capacity(self) -> int:
        return self.phi.shape[0]


def empty(capacity: int, steps: int, dim: int, shards: int = 1) -> Buffer:
    """An empty buffer of `capacity` episodes in all, split into `shards` equal shards."""
    if capacity % shards:
        raise ValueError(f"capacity {capacity} does not split into {shards} shards")
    return Buffer(trajectory=jnp.zeros((capacity, steps, dim), jnp.float32), phi=jnp.zeros((capacity,), jnp.float32),
                  valid=jnp.zeros((capacity,), bool), next=jnp.zeros((shards,), jnp.int32),
                  size=jnp.zeros((shards,), jnp.int32))


def add(buffer: Buffer, trajectory: jax.Array, phi: jax.Array, valid: jax.Array) -> Buffer:
    """Inserts n <= capacity episodes, overwriting the oldest once full."""
    n, capacity = phi.shape[0], buffer.capacity
    if n > capacity:
        raise ValueError(f"cannot insert {n} episodes into a buffer of {capacity}")
    slots = (buffer.next[0] + jnp.arange(n)) % capacity
    trajectory = jnp.where(valid[:, None, None], trajectory, 0.0)
    return buffer.replace(
        trajectory=buffer.trajectory.at[slots].set(trajectory),
        phi=buffer.phi.at[slots].set(jnp.where(valid, phi, 0.0)),
        valid=buffer.valid.at[slots].set(valid),
        next=(buffer.next + n) % capacity,
        size=jnp.minimum(buffer.size + n, capacity),
    )


def sample(buffer: Buffer, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """n episodes drawn uniformly (with replacement) from the filled slots: trajectory, phi,
    weight (1 for a valid episode, 0 for an invalid one or an empty buffer)."""
    index = jax.random.randint(key, (n,), 0, jnp.maximum(buffer.size[0], 1))
    weight = (buffer.valid[index] & (buffer.size[0] > 0)).astype(jnp.float32)
    return buffer.trajectory[index], buffer.phi[index], weight
