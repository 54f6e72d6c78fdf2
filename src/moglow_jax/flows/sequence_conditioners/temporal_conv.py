"""Causal dilated temporal convolutions: :class:`TemporalConv` and :class:`GatedTemporalConv`.

The network reads the same per-frame inputs as the recurrent conditioners (``u_t = concat(inputs_t, context_t)``);
the first layer's input projection ``g_t = u_t @ w_ih + b_ih`` is computed for all frames at once. Then, with
``L`` dilated blocks of kernel size 2 and dilations ``d_l = 2^l``::

    a^0_t = relu(g_t)
    a^{l+1}_t = a^l_t + relu(a^l_t @ w_ih^l + a^l_{t - d_l} @ w_past^l + b_ih^l)      l = 0 .. L-1
    output_t = a^L_t @ w_out + b_out

The gated variant (WaveNet's gate) keeps every activation bounded, as an LSTM's output is::

    a^0_t = tanh(g_t)
    [u, v] = a^l_t @ w_ih^l + a^l_{t - d_l} @ w_past^l + b_ih^l                       (2 H outputs)
    a^{l+1}_t = a^l_t + tanh(u) * sigmoid(v)

with ``a^l_t = 0`` for ``t < 0``: activations before the first frame are zero, as the recurrent networks' states
start at zero there. Frame ``t``'s output depends on inputs ``t - 2^L + 1 .. t``: the receptive field is ``2^L``
frames (64 frames, 3.2 s at 20 fps, for ``L = 6``).

Training evaluates a whole window with matrix products over all ``(frame, batch)`` rows at once: no loop over
time. Streaming keeps, per block, its last ``d_l`` inputs (a shift register), so one frame costs ``L`` small
products whatever the receptive field: the state is ``(2^L - 1, batch, hidden)``, block ``l``'s inputs
``a^l_{t-d_l} .. a^l_{t-1}`` (oldest first) at rows ``2^l - 1 .. 2^{l+1} - 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from ..base import Array, Params
from . import layers as L


def dilations(layers: int) -> tuple[int, ...]:
    """The dilation of each block: ``1, 2, 4, ..., 2^(layers-1)``."""
    return tuple(2**layer for layer in range(layers))


def receptive_field(layers: int) -> int:
    """Frames that one output sees, the current one included: ``1 + sum(dilations) = 2^layers``."""
    return 2**layers


def buffer_frames(layers: int) -> int:
    """Rows of the streaming state: ``sum(dilations) = 2^layers - 1``."""
    return 2**layers - 1


def _delay(a: Array, d: int, axis: int) -> Array:
    """``a`` shifted ``d`` frames later along ``axis``, zeros before the start."""
    t = a.shape[axis]
    if d >= t:
        return jnp.zeros_like(a)
    pad = [(0, 0)] * a.ndim
    pad[axis] = (d, 0)
    return jax.lax.slice_in_dim(jnp.pad(a, pad), 0, t, axis=axis)


@dataclass(frozen=True)
class TemporalConv:
    """A causal dilated temporal convolution of ``layers`` blocks (module docstring). Parameters ``{"net": [the
    input projection {"w_ih" (in, H), "b_ih"}, then per block {"w_ih", "w_past" (H, H), "b_ih"}], "out": {"w",
    "b"}}``; ``time_major``: sequences ``(T,) + batch + (.)``."""

    hidden: int
    layers: int = 2
    time_major: bool = False

    name: ClassVar[str] = "tcn"
    gated: ClassVar[bool] = False

    def __post_init__(self):
        L.check_sizes(type(self).__name__, self.hidden, self.layers)

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        """Uniform in ``±1/sqrt(fan_in)`` (PyTorch's ``Linear`` and ``Conv1d`` default); a gated block has ``2H``
        outputs."""
        in_dim += context_dim
        keys = jax.random.split(key, self.layers + 1)
        b_in = 1.0 / jnp.sqrt(in_dim)
        k1, k2 = jax.random.split(keys[0])
        u = lambda k, shape, b: jax.random.uniform(k, shape, dtype, -b, b)
        net = [{"w_ih": u(k1, (in_dim, self.hidden), b_in), "b_ih": u(k2, (self.hidden,), b_in)}]
        b_blk = 1.0 / jnp.sqrt(2.0 * self.hidden)
        out = 2 * self.hidden if self.gated else self.hidden
        for k in keys[1:]:
            k1, k2, k3 = jax.random.split(k, 3)
            net.append({"w_ih": u(k1, (self.hidden, out), b_blk), "w_past": u(k2, (self.hidden, out), b_blk),
                        "b_ih": u(k3, (out,), b_blk)})
        return {"net": net, "out": L.zero_output(self.hidden, out_dim, dtype)}

    def _first(self, g: Array) -> Array:
        return jnp.tanh(g) if self.gated else jax.nn.relu(g)

    def _block(self, p: dict, now: Array, past: Array) -> Array:
        pre = now @ p["w_ih"] + past @ p["w_past"] + p["b_ih"]
        if not self.gated:
            return now + jax.nn.relu(pre)
        u, v = jnp.split(pre, 2, axis=-1)
        return now + jnp.tanh(u) * jax.nn.sigmoid(v)

    def run_sequence(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        gx = L.first_projection(params["net"][0], inputs, context)
        flat = L.fold(gx, self.time_major)
        axis = 0 if self.time_major else 1
        a = self._first(flat)
        for d, p in zip(dilations(self.layers), params["net"][1:]):
            a = self._block(p, a, _delay(a, d, axis))
        return L.output(a, gx.shape[:-1], **params["out"])

    def zero_state(self, batch_shape: tuple[int, ...], dtype=jnp.float32):
        """Every block's past activations, zero: ``(2^layers - 1, prod(batch_shape), hidden)``."""
        return jnp.zeros((buffer_frames(self.layers), math.prod(batch_shape), self.hidden), dtype)

    def prepare(self, params: Params, in_dim: int) -> L.PreparedNetwork:
        """Weights split by input."""
        return L.prepare_network(params, in_dim, tuple(params["net"][1:]))

    def precompute(self, prepared: L.PreparedNetwork, state, context: Array | None = None) -> dict:
        """What a frame needs before its inputs: the context's projection."""
        return {"context": L.context_projection(prepared, context)}

    def step(self, params, state, inputs: Array, context: Array | None = None, precomputed: dict | None = None):
        p = L.as_prepared(self, params, inputs)
        pre = self.precompute(p, state, context) if precomputed is None else precomputed
        a = self._first(L.frame_projection(p, inputs, pre["context"]))
        rows = []
        for d, w in zip(dilations(self.layers), p.layers):
            past = state[d - 1 : 2 * d - 1]  # a^l_{t-d} .. a^l_{t-1}
            rows += [past[1:], a[None]]
            a = self._block(w, a, past[0])
        return L.output(a, inputs.shape[:-1], p.out_w, p.out_b), jnp.concatenate(rows, axis=0)


@dataclass(frozen=True)
class GatedTemporalConv(TemporalConv):
    """:class:`TemporalConv` with WaveNet's gate (module docstring), which keeps every activation bounded."""

    name: ClassVar[str] = "gtcn"
    gated: ClassVar[bool] = True
