"""The recurrent and feed-forward networks behind the sequence conditioners (:mod:`.sequence_conditioners`), as
plain parameter pytrees and functions.

Conventions follow PyTorch so that reference weights load one to one (weights stored transposed,
``x @ w_ih`` instead of ``w_ih @ x``):

* LSTM gates in the order ``i, f, g, o``; ``c' = σ(f) c + σ(i) tanh(g)``, ``h' = σ(o) tanh(c')``.
  ``two_biases=True`` keeps PyTorch's ``b_ih`` and ``b_hh``; ``False`` keeps one bias per layer.
* GRU gates ``r, z, n``; ``n = tanh(x W_in + b_in + r (h W_hn + b_hn))``, ``h' = (1 - z) n + z h``
  (always two biases: ``b_hn`` sits inside the reset gate).
* ``ff``: two ReLU hidden layers, no recurrence.
* ``tcn`` / ``gtcn``: a causal dilated temporal convolution (:mod:`.temporal_conv`), plain or gated;
  ``layers`` dilated blocks, its state the blocks' past activations.

The first layer's input projection ``x @ w_ih + b`` is computed by the caller for all frames at once
(and split into the pass-through part and the shared conditioning part); only ``h @ w_hh`` runs
inside the time loop. State: ``h`` and ``c`` arrays of shape ``(layers, batch, hidden)`` (``c`` unused
by the GRU and the feed-forward network, kept so that every kind has the same carry).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
from jax import lax

from . import temporal_conv

Kind = Literal["lstm", "gru", "ff", "tcn", "gtcn"]
GATES = {"lstm": 4, "gru": 3, "ff": 1, "tcn": 1, "gtcn": 1}
CONVOLUTIONS = ("tcn", "gtcn")


def init_network(key, kind: Kind, in_dim: int, hidden: int, layers: int, two_biases: bool = True, dtype=jnp.float32):
    """Parameters of the hidden layers (PyTorch's uniform(-1/sqrt(H), 1/sqrt(H)) init)."""
    if kind in CONVOLUTIONS:
        return temporal_conv.init(key, in_dim, hidden, layers, dtype, gated=kind == "gtcn")
    bound = 1.0 / jnp.sqrt(hidden)
    g = GATES[kind]
    out = []
    n_layers = 2 if kind == "ff" else layers
    for layer, k in enumerate(jax.random.split(key, n_layers)):
        d = in_dim if layer == 0 else hidden
        k1, k2, k3, k4 = jax.random.split(k, 4)
        u = lambda kk, shape: jax.random.uniform(kk, shape, dtype, -bound, bound)
        p = {"w_ih": u(k1, (d, g * hidden)), "b_ih": u(k3, (g * hidden,))}
        if kind != "ff":
            p["w_hh"] = u(k2, (hidden, g * hidden))
            if two_biases or kind == "gru":
                p["b_hh"] = u(k4, (g * hidden,))
        out.append(p)
    return out


def zero_state(kind: Kind, layers: int, batch: int, hidden: int, dtype=jnp.float32):
    """``(h, c)``; for ``tcn``, ``h`` is the past-activation buffer and ``c`` is empty, ``(0, batch, hidden)``."""
    if kind in CONVOLUTIONS:
        return temporal_conv.zero_state(layers, batch, hidden, dtype), jnp.zeros((0, batch, hidden), dtype)
    n = 1 if kind == "ff" else layers
    z = jnp.zeros((n, batch, hidden), dtype)
    return z, z


def _gate_scale(hidden: int, per_gate, dtype):
    """A constant ``(len(per_gate) * hidden,)`` vector repeating each gate's factor over its block."""
    return jnp.repeat(jnp.asarray(per_gate, dtype), hidden, total_repeat_length=len(per_gate) * hidden)


_LSTM_SCALE = (0.5, 0.5, 1.0, 0.5)  # tanh(scale * v) gives sigmoid (as 2s - 1) for i, f, o and tanh for g


def _lstm_cell(gates, c):
    """``(h', c', a)`` from the summed gate pre-activations ``(..., 4H)``; ``a = tanh(scale * gates)``.

    sigmoid(v) = (1 + tanh(v / 2)) / 2: one tanh over all four gates is about 5x cheaper on the CPU than three
    logistic calls and a tanh (XLA's logistic is slow there), and the same function.
    """
    a = jnp.tanh(gates * _gate_scale(gates.shape[-1] // 4, _LSTM_SCALE, gates.dtype))
    ti, tf, tg, to = jnp.split(a, 4, axis=-1)
    c = 0.5 * (1.0 + tf) * c + 0.5 * (1.0 + ti) * tg
    return 0.5 * (1.0 + to) * jnp.tanh(c), c, a


def cell(kind: Kind, p, gx, h, c):
    """One time step given the precomputed input projection ``gx`` (bias ``b_ih`` included)."""
    if kind not in ("lstm", "gru"):
        raise ValueError(kind)
    return cell_from_gates(kind, gx, h @ p["w_hh"] + p.get("b_hh", 0.0), h, c)


def cell_from_gates(kind: Kind, gx, gh, h, c):
    """One time step from both projections: ``gx = x @ w_ih + b_ih`` and ``gh = h @ w_hh + b_hh``."""
    if kind == "lstm":
        h, c, _ = _lstm_cell(gx + gh, c)
        return h, c
    if kind == "gru":
        xr, xz, xn = jnp.split(gx, 3, axis=-1)
        hr, hz, hn = jnp.split(gh, 3, axis=-1)
        rz = 0.5 * (1.0 + jnp.tanh(0.5 * (jnp.concatenate([xr, xz], -1) + jnp.concatenate([hr, hz], -1))))
        r, z = jnp.split(rz, 2, axis=-1)
        n = jnp.tanh(xn + r * hn)
        return (1.0 - z) * n + z * h, c
    raise ValueError(kind)


def _flat_weight_gradient(x, g):
    """``sum_rows x^T g`` for ``x (..., in)`` and ``g (..., out)`` as one product on ``(rows, .)`` operands, which avoids
    XLA's transpose of the batched contraction (it first copies ``g`` transposed); timings in benchmarks/."""
    return x.reshape(-1, x.shape[-1]).T @ g.reshape(-1, g.shape[-1])


@jax.custom_vjp
def project(x, w):
    """``x @ w`` over any leading axes; reverse mode gives ``dx = g @ w^T`` and ``dw`` by :func:`_flat_weight_gradient`
    (the same derivatives as autodiff, to float rounding; a test pins it). No forward-mode rule."""
    return x @ w


def _project_fwd(x, w):
    return x @ w, (x, w)


def _project_bwd(res, g):
    x, w = res
    return g @ w.T, _flat_weight_gradient(x, g)


project.defvjp(_project_fwd, _project_bwd)


@jax.custom_vjp
def project_data(x, w):
    """``x @ w`` for data ``x`` that takes no gradient (controls, past poses): reverse mode gives only ``dw`` (by
    :func:`_flat_weight_gradient`); the cotangent of ``x`` is zero by definition, as if ``x`` were wrapped in
    ``lax.stop_gradient``, so no ``g @ w^T`` is ever formed. No forward-mode rule."""
    return x @ w


def _project_data_bwd(res, g):
    x, w = res
    return jnp.zeros_like(x), _flat_weight_gradient(x, g)


project_data.defvjp(_project_fwd, _project_data_bwd)  # the same forward rule as project


def run_sequence(kind: Kind, layers_params, first_projection, fused_backward: bool = True, time_major: bool = False):
    """Hidden layers over a whole sequence, states starting at zero.

    ``first_projection``: ``(batch, T, G*H)`` (already ``x @ w_ih + b_ih`` for layer 0), or ``(T, batch, G*H)``
    with ``time_major=True``. Returns the top layer's outputs ``(batch, T, H)`` (``(T, batch, H)`` time-major).
    Time-major input saves two transposes per layer (the loops run over the leading axis). Each recurrent layer
    is one ``lax.scan`` over time whose body is only ``h @ w_hh`` and the gates; the next layer's input
    projection is one matrix product over all frames.

    ``fused_backward`` (LSTM only): reverse-mode derivatives come from :func:`lstm_layer`'s hand-written backward
    pass and from :func:`project` for the inter-layer projections (the same derivatives as autodiff to float
    rounding; a test pins it), which leaves the weight gradient ``sum_t h_{t-1}^T dgates_t`` to one matrix
    product after the loop instead of accumulating it in every iteration. It has no forward-mode rule
    (``jax.jvp``/``jacfwd``): pass False for those.
    """
    if kind in CONVOLUTIONS:
        return temporal_conv.run_sequence(layers_params, first_projection, time_major)
    if kind == "ff":
        h = jax.nn.relu(first_projection)
        p = layers_params[1]
        return jax.nn.relu(h @ p["w_ih"] + p["b_ih"])
    gx = first_projection if time_major else jnp.swapaxes(first_projection, 0, 1)  # (T, batch, G*H)
    hidden = layers_params[0]["w_hh"].shape[0]
    batch = gx.shape[1]
    fused = kind == "lstm" and fused_backward
    h_seq = None  # the layer below's outputs, from the second layer on
    for layer, p in enumerate(layers_params):
        if layer > 0:
            gx = (project(h_seq, p["w_ih"]) if fused else h_seq @ p["w_ih"]) + p["b_ih"]
        if fused:
            h_seq = lstm_layer(p["w_hh"], gx + p.get("b_hh", 0.0))
            continue
        h0 = jnp.zeros((batch, hidden), gx.dtype)

        def body(carry, g_t, p=p):
            h, c = cell(kind, p, g_t, *carry)
            return (h, c), h

        _, h_seq = lax.scan(body, (h0, h0), gx)
    return h_seq if time_major else jnp.swapaxes(h_seq, 0, 1)


def _lstm_forward_scan(w_hh, gates_in):
    zero = jnp.zeros(gates_in.shape[1:2] + w_hh.shape[:1], gates_in.dtype)

    def body(carry, g):
        h, c = carry
        h, c, a = _lstm_cell(g + h @ w_hh, c)
        return (h, c), (h, c, a)

    _, (hs, cs, acts) = lax.scan(body, (zero, zero), gates_in)
    return hs, cs, acts


@jax.custom_vjp
def lstm_layer(w_hh, gates_in):
    """One LSTM layer over time, states starting at zero: ``h_t`` for ``t = 0 .. T-1``, ``(T, batch, H)``.

    ``gates_in``: ``(T, batch, 4H)``, time-major, every bias already added (``x_t @ w_ih + b_ih + b_hh``);
    gates ``i, f, g, o`` as in PyTorch, ``gates_t = gates_in_t + h_{t-1} @ w_hh``.
    """
    return _lstm_forward_scan(w_hh, gates_in)[0]


def _lstm_layer_fwd(w_hh, gates_in):
    hs, cs, acts = _lstm_forward_scan(w_hh, gates_in)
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
    # One product for all frames, rather than an einsum over (t, b).
    return _flat_weight_gradient(h_prev, d_gates), d_gates


lstm_layer.defvjp(_lstm_layer_fwd, _lstm_layer_bwd)


def run_step(kind: Kind, layers_params, first_projection, state):
    """One frame: ``first_projection`` ``(batch, G*H)``; state ``(h, c)`` each ``(layers, batch, H)``."""
    if kind == "ff":
        return run_sequence(kind, layers_params, first_projection), state
    if kind in CONVOLUTIONS:
        top, buffer = temporal_conv.step(layers_params[1:], first_projection, state[0])
        return top, (buffer, state[1])
    hs, cs = state
    new_h, new_c = [], []
    gx, x = first_projection, None
    for layer, p in enumerate(layers_params):
        if layer > 0:
            gx = x @ p["w_ih"] + p["b_ih"]
        h, c = cell(kind, p, gx, hs[layer], cs[layer])
        new_h.append(h)
        new_c.append(c)
        x = h
    return x, (jnp.stack(new_h), jnp.stack(new_c))
