"""MoGlow's training pass as a wavefront (``MoGlowConfig(schedule="wavefront")``).

The same function as the sequential schedule (scan over flow steps, each recurrence scanning over time; a test
pins them equal), computed in one loop of ``T + K - 1`` iterations in which every flow step advances one frame
at once. It has ``K * layers`` times fewer loop iterations, each a batched matrix product over the K steps,
which may pay on accelerators; on a 2-core CPU it measured slower (``benchmarks/README.md``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from ..flows.coupling import affine_normalise
from ..flows.linear import LULinear
from . import recurrent

Array = jax.Array


def normalise_window(cfg, params, x: Array, cond: Array):
    """The K steps over all frames as a wavefront: iteration ``i`` runs step ``k`` on frame ``i - k`` for all
    k at once. Step k's frame t needs step k-1's output at frame t (made at iteration i-1) and its own
    recurrent state at frame t-1 (also iteration i-1), so T + K - 1 iterations suffice; each batches the K
    steps' actnorm, LU map, recurrent cells and coupling into batched matrix products."""
    b, t_len, d = x.shape
    k_steps, split = cfg.flow_steps, cfg.split
    an, net, out = params["actnorm"], params["net"], params["out"]
    w = jax.vmap(LULinear(d).weight)(params["linear"])  # (K, D, D), once per call
    lu_ld = jnp.sum(params["linear"]["log_abs_s"], axis=-1)  # (K,)
    an_ld = jnp.sum(an["logs"], axis=-1)
    # Biases broadcast over the batch axis of (K, B, features) activations.
    layers = [{n: (v[:, None, :] if v.ndim == 2 else v) for n, v in layer.items()} for layer in net]
    w0 = layers[0]["w_ih"]
    w_a, w_c = w0[:, :split], w0[:, split:]
    x_t = jnp.swapaxes(x, 0, 1)  # (T, B, D)
    cond_t = jnp.swapaxes(cond, 0, 1)  # (T, B, Dc)
    steps = jnp.arange(k_steps)
    hidden = cfg.hidden
    n_layers = len(net)
    zeros = jnp.zeros((k_steps, n_layers, b, hidden), x.dtype)

    def body(carry, i):
        prev, h, c = carry
        frame = jnp.clip(i - steps, 0, t_len - 1)  # the frame each step works on
        valid = ((i - steps) >= 0) & ((i - steps) < t_len)
        inp = jnp.concatenate([x_t[jnp.minimum(i, t_len - 1)][None], prev[:-1]], axis=0)  # (K, B, D)
        y = (inp + an["bias"][:, None, :]) * jnp.exp(an["logs"])[:, None, :]
        y = jnp.einsum("kbd,ked->kbe", y, w)
        z_a, x_b = y[..., :split], y[..., split:]
        gx = z_a @ w_a + jnp.einsum("kbc,kcg->kbg", cond_t[frame], w_c) + layers[0]["b_ih"]
        new_h, new_c, below = [], [], None
        for layer, p in enumerate(layers):
            if layer > 0:
                gx = below @ p["w_ih"] + p["b_ih"]
            hl, cl = recurrent.cell(cfg.network, p, gx, h[:, layer], c[:, layer])
            new_h.append(hl)
            new_c.append(cl)
            below = hl
        h_out = below @ out["w"] + out["b"][:, None, :]
        z_b, ld3 = affine_normalise(x_b, h_out, cfg.scale_kind)
        y = jnp.concatenate([z_a, z_b], axis=-1)
        keep = valid[:, None, None, None]
        h = jnp.where(keep, jnp.stack(new_h, axis=1), h)
        c = jnp.where(keep, jnp.stack(new_c, axis=1), c)
        ld = ld3 + (an_ld + lu_ld)[:, None]
        return (y, h, c), (y[-1], ld)

    if cfg.remat:
        body = jax.checkpoint(body, policy=jax.checkpoint_policies.dots_saveable)
    init = (jnp.zeros((k_steps, b, d), x.dtype), zeros, zeros)
    _, (z_seq, ld_seq) = lax.scan(body, init, jnp.arange(t_len + k_steps - 1))
    z = jnp.swapaxes(z_seq[k_steps - 1 :], 0, 1)  # frame t leaves the last step at iteration t + K - 1
    idx = jnp.arange(t_len)[:, None] + steps[None, :]
    log_det = jnp.sum(ld_seq[idx, steps[None, :]], axis=1)  # (T, B)
    return z, jnp.swapaxes(log_det, 0, 1)
