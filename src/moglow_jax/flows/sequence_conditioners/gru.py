"""A multi-layer GRU conditioner, in PyTorch's conventions (gates ``r, z, n``, two biases)::

    r, z = σ(x_t W_ir + b_ir + h_{t-1} W_hr + b_hr), σ(x_t W_iz + b_iz + h_{t-1} W_hz + b_hz)
    n = tanh(x_t W_in + b_in + r (h_{t-1} W_hn + b_hn)),     h_t = (1 - z) n + z h_{t-1}

State: ``h``, ``(layers, batch, hidden)``, zero before the first frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax.numpy as jnp
from jax import lax

from ..base import Array, Params
from . import layers as L


def gru_cell(gx: Array, gh: Array, h: Array) -> Array:
    """``h'`` from both projections: ``gx = x @ w_ih + b_ih`` and ``gh = h @ w_hh + b_hh``."""
    xr, xz, xn = jnp.split(gx, 3, axis=-1)
    hr, hz, hn = jnp.split(gh, 3, axis=-1)
    rz = 0.5 * (1.0 + jnp.tanh(0.5 * (jnp.concatenate([xr, xz], -1) + jnp.concatenate([hr, hz], -1))))
    r, z = jnp.split(rz, 2, axis=-1)
    n = jnp.tanh(xn + r * hn)
    return (1.0 - z) * n + z * h


@dataclass(frozen=True)
class GRU:
    """A multi-layer GRU conditioner (module docstring). Parameters ``{"net": [per layer {"w_ih", "b_ih", "w_hh",
    "b_hh"}], "out": {"w", "b"}}``; ``time_major``: sequences ``(T,) + batch + (.)``."""

    hidden: int
    layers: int = 2
    time_major: bool = False

    name: ClassVar[str] = "gru"

    def __post_init__(self):
        L.check_sizes("GRU", self.hidden, self.layers)

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        net = L.init_layers(key, in_dim + context_dim, self.hidden, self.layers, 3, True, True, dtype)
        return {"net": net, "out": L.zero_output(self.hidden, out_dim, dtype)}

    def run_sequence(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        gx = L.first_projection(params["net"][0], inputs, context)
        flat = L.fold(gx, self.time_major)
        seq = flat if self.time_major else jnp.swapaxes(flat, 0, 1)  # (T, batch, 3H)
        for layer, p in enumerate(params["net"]):
            if layer > 0:
                seq = seq @ p["w_ih"] + p["b_ih"]

            def body(h, g_t, p=p):
                h = gru_cell(g_t, h @ p["w_hh"] + p["b_hh"], h)
                return h, h

            _, seq = lax.scan(body, jnp.zeros((seq.shape[1], self.hidden), seq.dtype), seq)
        return L.output(seq if self.time_major else jnp.swapaxes(seq, 0, 1), gx.shape[:-1], **params["out"])

    def zero_state(self, batch_shape: tuple[int, ...], dtype=jnp.float32):
        return jnp.zeros((self.layers, math.prod(batch_shape), self.hidden), dtype)

    def prepare(self, params: Params, in_dim: int) -> L.PreparedNetwork:
        """Weights split by input."""
        return L.prepare_network(params, in_dim, tuple(params["net"]))

    def precompute(self, prepared: L.PreparedNetwork, state, context: Array | None = None) -> dict:
        """What a frame needs before its inputs: the context's projection and every layer's ``h_{t-1} @ w_hh + b_hh``."""
        recurrent = [h @ w["w_hh"] + w["b_hh"] for h, w in zip(state, prepared.layers)]
        return {"context": L.context_projection(prepared, context), "recurrent": jnp.stack(recurrent)}

    def step(self, params, state, inputs: Array, context: Array | None = None, precomputed: dict | None = None):
        p = L.as_prepared(self, params, inputs)
        pre = self.precompute(p, state, context) if precomputed is None else precomputed
        gx = L.frame_projection(p, inputs, pre["context"])
        new_h = []
        for layer, w in enumerate(p.layers):
            if layer > 0:
                gx = new_h[-1] @ w["w_ih"] + w["b_ih"]
            new_h.append(gru_cell(gx, pre["recurrent"][layer], state[layer]))
        return L.output(new_h[-1], inputs.shape[:-1], p.out_w, p.out_b), jnp.stack(new_h)
