"""A multi-layer LSTM conditioner, in PyTorch's conventions (gates ``i, f, g, o``)::

    gates_t = x_t @ w_ih + b_ih + h_{t-1} @ w_hh + b_hh
    c_t = σ(f) c_{t-1} + σ(i) tanh(g),     h_t = σ(o) tanh(c_t)

``two_biases=True`` keeps PyTorch's ``b_ih`` and ``b_hh``; ``False`` keeps one bias per layer. The first layer's
input projection is computed for all frames at once; only ``h @ w_hh`` runs inside the time loop. State:
``(h, c)``, each ``(layers, batch, hidden)``, zero before the first frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
from jax import lax

from ..base import Array, Params
from . import layers as L


def _gate_scale(hidden: int, per_gate, dtype):
    """A constant ``(len(per_gate) * hidden,)`` vector repeating each gate's factor over its block."""
    return jnp.repeat(jnp.asarray(per_gate, dtype), hidden, total_repeat_length=len(per_gate) * hidden)


_SCALE = (0.5, 0.5, 1.0, 0.5)  # tanh(scale * v) gives sigmoid (as 2s - 1) for i, f, o and tanh for g


def lstm_cell(gates: Array, c: Array) -> tuple[Array, Array, Array]:
    """``(h', c', a)`` from the summed gate pre-activations ``(..., 4H)``; ``a = tanh(scale * gates)``.

    sigmoid(v) = (1 + tanh(v / 2)) / 2: one tanh over all four gates is about 5x cheaper on the CPU than three
    logistic calls and a tanh (XLA's logistic is slow there), and the same function.
    """
    a = jnp.tanh(gates * _gate_scale(gates.shape[-1] // 4, _SCALE, gates.dtype))
    ti, tf, tg, to = jnp.split(a, 4, axis=-1)
    c = 0.5 * (1.0 + tf) * c + 0.5 * (1.0 + ti) * tg
    return 0.5 * (1.0 + to) * jnp.tanh(c), c, a


def _forward_scan(w_hh, gates_in):
    zero = jnp.zeros(gates_in.shape[1:2] + w_hh.shape[:1], gates_in.dtype)

    def body(carry, g):
        h, c = carry
        h, c, a = lstm_cell(g + h @ w_hh, c)
        return (h, c), (h, c, a)

    _, (hs, cs, acts) = lax.scan(body, (zero, zero), gates_in)
    return hs, cs, acts


@jax.custom_vjp
def lstm_layer(w_hh: Array, gates_in: Array) -> Array:
    """One LSTM layer over time, states starting at zero: ``h_t`` for ``t = 0 .. T-1``, ``(T, batch, H)``.

    ``gates_in``: ``(T, batch, 4H)``, time-major, every bias already added (``x_t @ w_ih + b_ih + b_hh``). Its
    reverse mode is hand-written: the loop forms only the gate derivatives and ``dh``, and the weight gradient
    ``sum_t h_{t-1}^T dgates_t`` is one product after it (the same derivatives as autodiff; a test pins it).
    """
    return _forward_scan(w_hh, gates_in)[0]


def _lstm_layer_fwd(w_hh, gates_in):
    hs, cs, acts = _forward_scan(w_hh, gates_in)
    return hs, (w_hh, hs, cs, acts)


def _lstm_layer_bwd(residuals, d_hs):
    w_hh, hs, cs, acts = residuals
    zero = jnp.zeros_like(hs[:1])
    c_prev = jnp.concatenate([zero, cs[:-1]], axis=0)
    h_prev = jnp.concatenate([zero, hs[:-1]], axis=0)
    # Everything that does not depend on the incoming derivatives is computed for all frames at once,
    # outside the loop, so the loop body is two multiply-adds, one product with w_hh^T and the carry.
    # With s = (1 + t) / 2 for t = tanh(v / 2): ds/dv = (1 - t^2) / 4.
    ti, tf, tg, to = jnp.split(acts, 4, axis=-1)
    tc = jnp.tanh(cs)
    gate_factor = jnp.concatenate(  # d gate pre-activation = gate_factor * [dc, dc, dc, dh]
        [tg * 0.25 * (1.0 - ti * ti), c_prev * 0.25 * (1.0 - tf * tf), 0.5 * (1.0 + ti) * (1.0 - tg * tg),
         tc * 0.25 * (1.0 - to * to)],
        axis=-1,
    )
    dc_from_dh = 0.5 * (1.0 + to) * (1.0 - tc * tc)  # dc_t = dh_t * this + (dc_{t+1} * f_{t+1})
    forget = 0.5 * (1.0 + tf)
    w_t = w_hh.T

    def body(carry, xs):
        dh_next, dc_next = carry  # d loss / d h_t and d c_t through frame t + 1
        dh_out, factor, dc_dh, f = xs
        dh = dh_out + dh_next
        dc = dh * dc_dh + dc_next
        d_pre = factor * jnp.concatenate([dc, dc, dc, dh], axis=-1)
        return (d_pre @ w_t, dc * f), d_pre

    init = (jnp.zeros_like(hs[0]), jnp.zeros_like(hs[0]))
    _, d_gates = lax.scan(body, init, (d_hs, gate_factor, dc_from_dh, forget), reverse=True)
    return L.flat_weight_gradient(h_prev, d_gates), d_gates  # one product for all frames


lstm_layer.defvjp(_lstm_layer_fwd, _lstm_layer_bwd)


def run_layers(net: list[dict], gx: Array, fused_backward: bool = True) -> Array:
    """The hidden layers over a whole time-major sequence: ``gx`` ``(T, batch, 4H)`` is the first layer's input
    projection (``b_ih`` included); returns the top layer's ``h_t``, ``(T, batch, H)``. ``fused_backward``: reverse
    mode through :func:`lstm_layer` and :func:`layers.project`; False: plain autodiff through scanned cells."""
    batch, hidden = gx.shape[1], net[0]["w_hh"].shape[0]
    h_seq = None  # the layer below's outputs, from the second layer on
    for layer, p in enumerate(net):
        if layer > 0:
            gx = (L.project(h_seq, p["w_ih"]) if fused_backward else h_seq @ p["w_ih"]) + p["b_ih"]
        if fused_backward:
            h_seq = lstm_layer(p["w_hh"], gx + p.get("b_hh", 0.0))
            continue
        h0 = jnp.zeros((batch, hidden), gx.dtype)

        def body(carry, g_t, p=p):
            h, c, _ = lstm_cell(g_t + carry[0] @ p["w_hh"] + p.get("b_hh", 0.0), carry[1])
            return (h, c), h

        _, h_seq = lax.scan(body, (h0, h0), gx)
    return h_seq


@dataclass(frozen=True)
class LSTM:
    """A multi-layer LSTM conditioner (module docstring). Parameters ``{"net": [per layer {"w_ih", "b_ih", "w_hh",
    "b_hh"}], "out": {"w", "b"}}``.

    ``fused_backward``: reverse-mode derivatives from the hand-written backward pass (:func:`lstm_layer`; the same
    derivatives as autodiff to float rounding). It has no forward-mode rule: set False for ``jax.jvp`` /
    ``jax.jacfwd``. ``context_is_data`` (with ``fused_backward``): the context takes no gradient (controls and past
    poses are data), so reverse mode forms only its projection's weight gradient. ``time_major``: sequences
    ``(T,) + batch + (.)``, the layout the recurrence runs in.
    """

    hidden: int
    layers: int = 2
    two_biases: bool = True
    fused_backward: bool = True
    time_major: bool = False
    context_is_data: bool = False

    name: ClassVar[str] = "lstm"

    def __post_init__(self):
        L.check_sizes("LSTM", self.hidden, self.layers)

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        net = L.init_layers(key, in_dim + context_dim, self.hidden, self.layers, 4, True, self.two_biases, dtype)
        return {"net": net, "out": L.zero_output(self.hidden, out_dim, dtype)}

    def run_sequence(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        gx = L.first_projection(params["net"][0], inputs, context, self.fused_backward, self.context_is_data)
        flat = L.fold(gx, self.time_major)
        top = run_layers(params["net"], flat if self.time_major else jnp.swapaxes(flat, 0, 1), self.fused_backward)
        return L.output(top if self.time_major else jnp.swapaxes(top, 0, 1), gx.shape[:-1], **params["out"])

    def zero_state(self, batch_shape: tuple[int, ...], dtype=jnp.float32):
        z = jnp.zeros((self.layers, math.prod(batch_shape), self.hidden), dtype)
        return z, z

    def prepare(self, params: Params, in_dim: int) -> L.PreparedNetwork:
        """Weights split by input, every layer's ``b_hh`` filled in (zeros for a one-bias layer)."""
        layers = tuple({"w_ih": p["w_ih"], "b_ih": p["b_ih"], "w_hh": p["w_hh"],
                        "b_hh": p.get("b_hh", jnp.zeros_like(p["b_ih"]))} for p in params["net"])
        return L.prepare_network(params, in_dim, layers)

    def precompute(self, prepared: L.PreparedNetwork, state, context: Array | None = None) -> dict:
        """What a frame needs before its inputs: the context's projection and every layer's ``h_{t-1} @ w_hh + b_hh``."""
        recurrent = [h @ w["w_hh"] + w["b_hh"] for h, w in zip(state[0], prepared.layers)]
        return {"context": L.context_projection(prepared, context), "recurrent": jnp.stack(recurrent)}

    def step(self, params, state, inputs: Array, context: Array | None = None, precomputed: dict | None = None):
        p = L.as_prepared(self, params, inputs)
        pre = self.precompute(p, state, context) if precomputed is None else precomputed
        gx = L.frame_projection(p, inputs, pre["context"])
        hs, cs = state
        new_h, new_c = [], []
        for layer, w in enumerate(p.layers):
            if layer > 0:
                gx = new_h[-1] @ w["w_ih"] + w["b_ih"]
            h, c, _ = lstm_cell(gx + pre["recurrent"][layer], cs[layer])
            new_h.append(h)
            new_c.append(c)
        return L.output(new_h[-1], inputs.shape[:-1], p.out_w, p.out_b), (jnp.stack(new_h), jnp.stack(new_c))
