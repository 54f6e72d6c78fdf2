"""Causal dilated temporal convolution: a conditioner for MoGlow's couplings (``network="tcn"`` or ``"gtcn"``).

The network reads the same per-frame inputs as the recurrent conditioners (``u_t = concat(z_a_t, cond_t)``),
and the caller computes the first layer's input projection ``g_t = u_t @ w_ih + b_ih`` for all frames at
once, exactly as for the LSTM. Then, with ``L`` dilated blocks of kernel size 2 and dilations ``d_l = 2^l``::

    a^0_t = relu(g_t)
    a^{l+1}_t = a^l_t + relu(a^l_t @ w_ih^l + a^l_{t - d_l} @ w_past^l + b_ih^l)      l = 0 .. L-1
    output_t = a^L_t                                                                (hidden,)

The gated variant (``gtcn``, WaveNet's gate) keeps every activation bounded, as an LSTM's output is::

    a^0_t = tanh(g_t)
    [u, v] = a^l_t @ w_ih^l + a^l_{t - d_l} @ w_past^l + b_ih^l                       (2 H outputs)
    a^{l+1}_t = a^l_t + tanh(u) * sigmoid(v)

with ``a^l_t = 0`` for ``t < 0``: activations before the first predicted frame of a window are zero, as the
recurrent networks' states start at zero there. Frame ``t``'s output depends on inputs ``t - 2^L + 1 .. t``:
the receptive field is ``2^L`` frames (64 frames, 3.2 s at 20 fps, for ``L = 6``).

Training evaluates a whole window with matrix products over all ``(frame, batch)`` rows at once: no loop over
time. Streaming keeps, per block, its last ``d_l`` inputs (a shift register), so one frame costs ``L`` small
products whatever the receptive field: the state is ``(2^L - 1, batch, hidden)``, block ``l``'s inputs
``a^l_{t-d_l} .. a^l_{t-1}`` (oldest first) at rows ``2^l - 1 .. 2^{l+1} - 2``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def dilations(layers: int) -> tuple[int, ...]:
    """The dilation of each block: ``1, 2, 4, ..., 2^(layers-1)``."""
    return tuple(2**layer for layer in range(layers))


def receptive_field(layers: int) -> int:
    """Frames that one output sees, the current one included: ``1 + sum(dilations) = 2^layers``."""
    return 2**layers


def buffer_frames(layers: int) -> int:
    """Rows of the streaming state: ``sum(dilations) = 2^layers - 1``."""
    return 2**layers - 1


def init(key, in_dim: int, hidden: int, layers: int, dtype=jnp.float32, gated: bool = False) -> list[dict]:
    """Parameters: the input projection (``w_ih (in_dim, H)``, ``b_ih``) then ``layers`` blocks (``w_ih`` for
    the current frame, ``w_past`` for the dilated past frame, each ``(H, H)``, ``(H, 2H)`` when gated, and
    ``b_ih``), uniform in ``±1/sqrt(fan_in)`` (PyTorch's ``Linear`` and ``Conv1d`` default)."""
    keys = jax.random.split(key, layers + 1)
    b_in = 1.0 / jnp.sqrt(in_dim)
    k1, k2 = jax.random.split(keys[0])
    u = lambda k, shape, b: jax.random.uniform(k, shape, dtype, -b, b)
    net = [{"w_ih": u(k1, (in_dim, hidden), b_in), "b_ih": u(k2, (hidden,), b_in)}]
    b_blk = 1.0 / jnp.sqrt(2.0 * hidden)
    out = 2 * hidden if gated else hidden
    for k in keys[1:]:
        k1, k2, k3 = jax.random.split(k, 3)
        net.append({"w_ih": u(k1, (hidden, out), b_blk), "w_past": u(k2, (hidden, out), b_blk),
                    "b_ih": u(k3, (out,), b_blk)})
    return net


def _first(blocks, g):
    """``a^0`` from the input projection: ``tanh`` for the gated variant (its blocks have 2H outputs), else ReLU."""
    gated = bool(blocks) and blocks[-1]["b_ih"].shape[-1] == 2 * g.shape[-1]
    return jnp.tanh(g) if gated else jax.nn.relu(g)


def _block(p, now, past):
    pre = now @ p["w_ih"] + past @ p["w_past"] + p["b_ih"]
    if pre.shape[-1] == now.shape[-1]:
        return now + jax.nn.relu(pre)
    u, v = jnp.split(pre, 2, axis=-1)
    return now + jnp.tanh(u) * jax.nn.sigmoid(v)


def _delay(a, d: int, axis: int):
    """``a`` shifted ``d`` frames later along ``axis``, zeros before the start."""
    t = a.shape[axis]
    if d >= t:
        return jnp.zeros_like(a)
    pad = [(0, 0)] * a.ndim
    pad[axis] = (d, 0)
    return jax.lax.slice_in_dim(jnp.pad(a, pad), 0, t, axis=axis)


def run_sequence(net, first_projection, time_major: bool = False):
    """Outputs for every frame of a window: ``first_projection`` ``(batch, T, H)`` (``(T, batch, H)`` with
    ``time_major``), already ``u_t @ w_ih + b_ih``; returns the same layout."""
    axis = 0 if time_major else 1
    a = _first(net[1:], first_projection)
    for d, p in zip(dilations(len(net) - 1), net[1:]):
        a = _block(p, a, _delay(a, d, axis))
    return a


def zero_state(layers: int, batch: int, hidden: int, dtype=jnp.float32):
    """The streaming state at a window's start: every past activation zero, ``(2^layers - 1, batch, H)``."""
    return jnp.zeros((buffer_frames(layers), batch, hidden), dtype)


def step(blocks, first_projection, buffer):
    """One frame: ``first_projection`` ``(batch, H)``; ``blocks``: the parameters after the input projection
    (``net[1:]``); ``buffer``: the state from :func:`zero_state` or the previous call. Returns the output
    ``(batch, H)`` and the next state."""
    a = _first(blocks, first_projection)
    rows = []
    for d, p in zip(dilations(len(blocks)), blocks):
        past = buffer[d - 1 : 2 * d - 1]  # a^l_{t-d} .. a^l_{t-1}
        rows += [past[1:], a[None]]
        a = _block(p, a, past[0])
    return a, jnp.concatenate(rows, axis=0)
