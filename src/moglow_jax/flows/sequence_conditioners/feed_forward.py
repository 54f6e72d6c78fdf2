"""A per-frame feed-forward conditioner: two ReLU layers of ``hidden`` units on ``concat(inputs_t, context_t)``, no
state over time (its state is the empty tuple), so frame ``t``'s output depends on frame ``t`` alone."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from ..base import Array, Params
from . import layers as L


@dataclass(frozen=True)
class FeedForward:
    """Parameters ``{"net": [{"w_ih", "b_ih"}, {"w_ih", "b_ih"}], "out": {"w", "b"}}``; any layout of the leading
    axes (each frame is its own example)."""

    hidden: int

    name: ClassVar[str] = "ff"

    def __post_init__(self):
        L.check_sizes("FeedForward", self.hidden)

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        net = L.init_layers(key, in_dim + context_dim, self.hidden, 2, 1, False, False, dtype)
        return {"net": net, "out": L.zero_output(self.hidden, out_dim, dtype)}

    @staticmethod
    def _top(gx: Array, upper: dict) -> Array:
        return jax.nn.relu(jax.nn.relu(gx) @ upper["w_ih"] + upper["b_ih"])

    def run_sequence(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        gx = L.first_projection(params["net"][0], inputs, context)
        return L.output(self._top(gx, params["net"][1]), gx.shape[:-1], **params["out"])

    def zero_state(self, batch_shape: tuple[int, ...], dtype=jnp.float32):
        return ()

    def prepare(self, params: Params, in_dim: int) -> L.PreparedNetwork:
        """Weights split by input."""
        return L.prepare_network(params, in_dim, (params["net"][1],))

    def precompute(self, prepared: L.PreparedNetwork, state, context: Array | None = None) -> dict:
        """What a frame needs before its inputs: the context's projection."""
        return {"context": L.context_projection(prepared, context)}

    def step(self, params, state, inputs: Array, context: Array | None = None, precomputed: dict | None = None):
        p = L.as_prepared(self, params, inputs)
        pre = self.precompute(p, state, context) if precomputed is None else precomputed
        top = self._top(L.frame_projection(p, inputs, pre["context"]), p.layers[0])
        return L.output(top, inputs.shape[:-1], p.out_w, p.out_b), state
