"""The fixed-length model's window conditioner: a plain, non-causal network over whole windows."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .base import Array, Params
from .multiscale import temporal_features


@dataclass(frozen=True)
class WindowConv:
    """``concat(inputs, context)`` through a width-3 convolution over time (frames ``t-1, t, t+1``, zeros beyond the
    ends), ReLU, a width-1 layer, ReLU, and a zero-initialised width-1 output layer. Windows ``batch + (T, .)``.

    Output ``t`` sees frame ``t + 1``, so there is no one-frame pass: a coupling with it (``whole_window``) has
    ``forward`` and ``inverse`` over whole windows only. Parameters ``{"w1", "b1", "w2", "b2", "w3", "b3"}``
    (Glorot-normal hidden weights, zero biases); ``init`` takes the sizes as a sequence conditioner's does.
    """

    hidden: int

    #: A coupling calls ``init(key, in_dim, context_dim, out_dim, dtype)`` and ``apply(params, inputs, context)``
    #: over whole windows, and has no one-frame passes.
    whole_window = True

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        k1, k2 = jax.random.split(key)
        glorot = lambda k, shape: jax.random.normal(k, shape, dtype) * jnp.sqrt(2.0 / (shape[0] + shape[1]))
        return {
            "w1": glorot(k1, (3 * (in_dim + context_dim), self.hidden)), "b1": jnp.zeros((self.hidden,), dtype),
            "w2": glorot(k2, (self.hidden, self.hidden)), "b2": jnp.zeros((self.hidden,), dtype),
            "w3": jnp.zeros((self.hidden, out_dim), dtype), "b3": jnp.zeros((out_dim,), dtype),
        }

    def apply(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        u = inputs if context is None else jnp.concatenate([inputs, context], axis=-1)
        h = jax.nn.relu(temporal_features(u) @ params["w1"] + params["b1"])
        h = jax.nn.relu(h @ params["w2"] + params["b2"])
        return h @ params["w3"] + params["b3"]
