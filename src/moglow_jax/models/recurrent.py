"""Recurrent and feed-forward conditioner networks for MoGlow's couplings, as plain parameter pytrees.

Conventions follow PyTorch so that reference weights load one to one (weights stored transposed,
``x @ w_ih`` instead of ``w_ih @ x``):

* LSTM gates in the order ``i, f, g, o``; ``c' = σ(f) c + σ(i) tanh(g)``, ``h' = σ(o) tanh(c')``.
  ``two_biases=True`` keeps PyTorch's ``b_ih`` and ``b_hh``; ``False`` keeps one bias per layer.
* GRU gates ``r, z, n``; ``n = tanh(x W_in + b_in + r (h W_hn + b_hn))``, ``h' = (1 - z) n + z h``
  (always two biases: ``b_hn`` sits inside the reset gate).
* ``ff``: two ReLU hidden layers, no recurrence.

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

Kind = Literal["lstm", "gru", "ff"]
GATES = {"lstm": 4, "gru": 3, "ff": 1}


def init_network(key, kind: Kind, in_dim: int, hidden: int, layers: int, two_biases: bool = True, dtype=jnp.float32):
    """Parameters of the hidden layers (PyTorch's uniform(-1/sqrt(H), 1/sqrt(H)) init)."""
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
    n = 1 if kind == "ff" else layers
    z = jnp.zeros((n, batch, hidden), dtype)
    return z, z


def _cell(kind: Kind, p, gx, h, c):
    """One time step given the precomputed input projection ``gx`` (bias ``b_ih`` included)."""
    if kind == "lstm":
        gates = gx + h @ p["w_hh"] + p.get("b_hh", 0.0)
        i, f, g, o = jnp.split(gates, 4, axis=-1)
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        return jax.nn.sigmoid(o) * jnp.tanh(c), c
    if kind == "gru":
        gh = h @ p["w_hh"] + p["b_hh"]
        xr, xz, xn = jnp.split(gx, 3, axis=-1)
        hr, hz, hn = jnp.split(gh, 3, axis=-1)
        r = jax.nn.sigmoid(xr + hr)
        z = jax.nn.sigmoid(xz + hz)
        n = jnp.tanh(xn + r * hn)
        return (1.0 - z) * n + z * h, c
    raise ValueError(kind)


def run_sequence(kind: Kind, layers_params, first_projection):
    """Hidden layers over a whole sequence, states starting at zero.

    ``first_projection``: ``(batch, T, G*H)`` (already ``x @ w_ih + b_ih`` for layer 0). Returns the top
    layer's outputs ``(batch, T, H)``. Each recurrent layer is one ``lax.scan`` over time whose body is
    only ``h @ w_hh`` and the gates; the next layer's input projection is one matrix product over all frames.
    """
    if kind == "ff":
        h = jax.nn.relu(first_projection)
        p = layers_params[1]
        return jax.nn.relu(h @ p["w_ih"] + p["b_ih"])
    gx = first_projection
    hidden = layers_params[0]["w_hh"].shape[0]
    batch = gx.shape[0]
    for layer, p in enumerate(layers_params):
        if layer > 0:
            gx = h_seq @ p["w_ih"] + p["b_ih"]
        h0 = jnp.zeros((batch, hidden), gx.dtype)

        def body(carry, g_t, p=p):
            h, c = _cell(kind, p, g_t, *carry)
            return (h, c), h

        _, h_seq = lax.scan(body, (h0, h0), jnp.swapaxes(gx, 0, 1))
        h_seq = jnp.swapaxes(h_seq, 0, 1)
    return h_seq


def run_step(kind: Kind, layers_params, first_projection, state):
    """One frame: ``first_projection`` ``(batch, G*H)``; state ``(h, c)`` each ``(layers, batch, H)``."""
    if kind == "ff":
        return run_sequence(kind, layers_params, first_projection), state
    hs, cs = state
    new_h, new_c = [], []
    gx = first_projection
    for layer, p in enumerate(layers_params):
        if layer > 0:
            gx = x @ p["w_ih"] + p["b_ih"]
        h, c = _cell(kind, p, gx, hs[layer], cs[layer])
        new_h.append(h)
        new_c.append(c)
        x = h
    return x, (jnp.stack(new_h), jnp.stack(new_c))
