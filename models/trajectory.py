"""The trajectory-aware stiffness estimator of active perception (paper Sec. II-C).

Input: the whole episode as a sequence, 81 steps x 101 features (the 97-D observation, i.e.
22-D state and 75-D deformation, and the 4-D action), normalised upstream. Temporal
convolutions see local dynamics (how the cable answers an action over a few steps), then
multi-head self-attention over all steps relates an action to a response seconds later
("delayed action-response dependencies"), then a mean over time and a sigmoid regress phi.

Choices the paper leaves open, and ours: two 'SAME'-padded Conv1d layers of 128 channels
(kernel 5) with GELU; learned positional embeddings (the step index matters: the same motion
means something else before and after the grasp); one pre-LayerNorm transformer block with
4 heads and a 2x MLP; no dropout. An episode mask lets padded or masked steps be ignored.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class TrajectoryEstimator(nn.Module):
    conv_channels: Sequence[int] = (128, 128)
    kernel: int = 5
    heads: int = 4
    blocks: int = 1
    max_steps: int = 81

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """x (B, T, 101), mask (B, T) of valid steps (default all) -> phi (B,)."""
        steps = x.shape[-2]
        if mask is None:
            mask = jnp.ones(x.shape[:-1], bool)
        # Masked steps are zeroed first: the convolutions would otherwise carry their content
        # into the neighbouring valid steps.
        x = jnp.where(mask[..., None], x, 0.0)
        for width in self.conv_channels:
            x = nn.gelu(nn.Conv(width, (self.kernel,), padding="SAME")(x))
        width = x.shape[-1]
        position = self.param("position", nn.initializers.normal(0.02), (self.max_steps, width))
        x = x + position[:steps]
        attend = nn.make_attention_mask(mask, mask)
        for _ in range(self.blocks):
            h = nn.LayerNorm()(x)
            x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads)(h, h, mask=attend)
            h = nn.LayerNorm()(x)
            x = x + nn.Dense(width)(nn.gelu(nn.Dense(2 * width)(h)))
        x = nn.LayerNorm()(x)
        weights = mask[..., None].astype(x.dtype)
        pooled = jnp.sum(x * weights, axis=-2) / jnp.maximum(jnp.sum(weights, axis=-2), 1.0)
        return nn.sigmoid(nn.Dense(1)(nn.gelu(nn.Dense(64)(pooled))))[..., 0]
