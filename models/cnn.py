"""The paper's supervised stiffness estimator (Sec. II-B): a 3-layer 1D CNN over time.

    input (B, 81, 75): node displacements, normalised per channel (see mjx_dlo.supervised)
    Conv1d 75->64, kernel 7 -> BatchNorm -> ReLU
    Conv1d 64->128, kernel 5 -> BatchNorm -> ReLU
    Conv1d 128->256, kernel 3 -> BatchNorm -> ReLU
    temporal (adaptive) average pooling -> (B, 256)
    Dense 256->64 -> ReLU -> Dense 64->1 -> sigmoid = phi in (0, 1)

Choices the paper leaves open, and ours:
  * padding 'SAME' (zero padding, stride 1): the 81 steps keep their length through all three
    layers, so the pooling averages over the whole episode, the t = 0 and the final static
    steps included. (PyTorch's `padding=k//2` is the same thing for odd kernels.)
  * convolutions keep their bias (PyTorch's Conv1d default); BatchNorm follows PyTorch's
    BatchNorm1d: momentum 0.1 of the new batch (Flax `momentum=0.9`), epsilon 1e-5, learned
    scale and offset; running statistics are used at evaluation.
  * ReLU in the MLP head between its two layers; no dropout (the paper names none).
  * initialisation: Flax defaults (LeCun normal kernels, zero biases).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax


class StiffnessCNN(nn.Module):
    channels: Sequence[int] = (64, 128, 256)
    kernels: Sequence[int] = (7, 5, 3)
    hidden: int = 64

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        """x (B, T, C) -> phi (B,)."""
        for width, kernel in zip(self.channels, self.kernels, strict=True):
            x = nn.Conv(width, (kernel,), padding="SAME")(x)
            x = nn.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=1e-5)(x)
            x = nn.relu(x)
        x = x.mean(axis=-2)  # temporal average pooling
        x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.sigmoid(nn.Dense(1)(x))[..., 0]
