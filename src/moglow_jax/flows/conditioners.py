"""Conditioner networks for coupling layers.

Interface: a Flax module whose ``__call__(inputs, context)`` maps ``batch + (d_in,)`` inputs and an
optional ``batch + (context_dim,)`` context to ``batch + (out_dim,)`` outputs. The coupling layer tells
you ``out_dim`` (:attr:`AffineCoupling.conditioner_out_dim`). The last layer must be zero-initialised
so that a fresh coupling is the identity.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp

from .base import Array


class MLP(nn.Module):
    """``concat(inputs, context)`` -> ReLU hidden layers -> zero-initialised linear output."""

    out_dim: int
    hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, inputs: Array, context: Array | None = None) -> Array:
        h = inputs if context is None else jnp.concatenate([inputs, context], axis=-1)
        for width in self.hidden:
            h = nn.relu(nn.Dense(width)(h))
        return nn.Dense(self.out_dim, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros)(h)
