"""MoGlow's generative direction for one frame, laid out for speed (:class:`GenerationPlan`).

The same maths as the flow's own one-frame generative pass (``moglow.generate_from_latent`` with ``plan=False``
runs :meth:`moglow_jax.flows.Stack.forward_step`); a test pins the two equal, for every conditioner. What differs
is the layout: the weights each flow step reads are copied out once per set of parameters, and at small batches
every product that does not depend on the previous step's output is computed before the flow-step loop.
Measured against the plain path by ``benchmarks/variants.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ..flows import recurrent, temporal_conv
from ..flows.actnorm import ActNorm
from ..flows.linear import LULinear

Array = jax.Array


def inverse_linear_weights(cfg, params) -> Array:
    """``M_k`` with ``x = z @ M_k`` equal to step k's generative LU map ``W_k^{-1} z``: ``(K, D, D)``,
    by the layer's own triangular solves applied to the identity. A rollout computes it once, not per frame."""
    eye = jnp.eye(cfg.pose_dim, dtype=params["linear"]["lower"].dtype)
    return jax.vmap(lambda p: LULinear(cfg.pose_dim).forward(p, eye)[0])(params["linear"])


#: Largest batch whose generation step computes the conditioning and recurrent products of all K steps before
#: the flow-step loop; larger batches compute them per step inside it.
HOIST_MAX_BATCH = 8


class GenerationPlan(NamedTuple):
    """Constants of the generative direction, laid out once per set of parameters (:func:`generation_plan`).

    ``cond_weights``: ``(cond_dim, K*G*H)``, the conditioning rows of every step's first-layer input weights side
    by side, so one product per frame projects ``cond_t`` for all K steps. ``steps``: a tuple of K pytrees, step
    k's own weights as separate arrays (``actnorm``; ``inverse``, :func:`inverse_linear_weights`; ``pass``, the
    pass-through rows of the first layer and its bias; ``cond``, its conditioning rows; ``recurrent``, each
    layer's ``w_hh`` and ``b_hh``; ``upper``, the input weights of layers above the first; ``out``). The flow-step
    loop picks step k's arrays with ``lax.switch``: slicing step k out of a stacked weight inside the loop copies
    it, which at batch 1 costs more than the product itself.
    """

    cond_weights: Array
    steps: tuple


def _network(params):
    """The couplings' conditioner weights (stacked over the K steps): hidden layers and output layer."""
    conditioner = params["coupling"]["conditioner"]
    return conditioner["net"], conditioner["out"]


def recurrent_bias(layer) -> Array:
    """``b_hh`` of a recurrent layer, zeros for a layer that keeps one bias (``two_biases=False``)."""
    return layer.get("b_hh", jnp.zeros_like(layer["b_ih"]))


def generation_plan(cfg, params) -> GenerationPlan:
    """Per-parameter constants for :func:`generate` (``moglow.step`` and ``moglow.generate_from_latent``); a rollout
    or a streaming loop computes it once (copies of the weights the flow-step loop reads, laid out per step) and reuses it."""
    net, out = _network(params)
    w = net[0]["w_ih"]  # (K, split + cond_dim, G*H)
    k_steps, _, gh = w.shape
    cond_w = jnp.moveaxis(w[:, cfg.split :], 0, 1).reshape(cfg.cond_dim, k_steps * gh)
    stacked = {  # every entry (K, ...); unstacked below into one pytree per step
        "actnorm": params["actnorm"],
        "inverse": inverse_linear_weights(cfg, params),
        "pass": {"w": w[:, : cfg.split], "b": net[0]["b_ih"]},
        "cond": w[:, cfg.split :],
        "recurrent": ([{"w_hh": layer["w_hh"], "b_hh": recurrent_bias(layer)} for layer in net]
                      if cfg.network in ("lstm", "gru") else []),
        "upper": [{k: v for k, v in layer.items() if k not in ("w_hh", "b_hh")} for layer in net[1:]],
        "out": out,
    }
    steps = tuple(jax.tree_util.tree_map(lambda a, k=k: a[k], stacked) for k in range(k_steps))
    return GenerationPlan(cond_w, steps)


def generate_step(cfg, w, z, cond, cond_proj, rec_proj, h, c):
    """Flow step k in the generative direction, ``w`` its weights from :class:`GenerationPlan`. ``cond_proj``:
    ``cond_t @ W_cond_k``, or None to compute it from ``cond``; ``rec_proj``: ``(layers, batch, G*H)``
    recurrent products, or None to compute them."""
    z_a, z_b = z[:, : cfg.split], z[:, cfg.split :]
    gx = z_a @ w["pass"]["w"] + w["pass"]["b"] + (cond @ w["cond"] if cond_proj is None else cond_proj)
    if cfg.network == "ff":
        below = jax.nn.relu(jax.nn.relu(gx) @ w["upper"][0]["w_ih"] + w["upper"][0]["b_ih"])
    elif cfg.network in recurrent.CONVOLUTIONS:
        below, h = temporal_conv.step(w["upper"], gx, h)
    else:
        new_h, new_c = [], []
        for layer in range(cfg.num_layers):
            if layer > 0:
                gx = below @ w["upper"][layer - 1]["w_ih"] + w["upper"][layer - 1]["b_ih"]
            rec = w["recurrent"][layer]
            gh = rec_proj[layer] if rec_proj is not None else h[layer] @ rec["w_hh"] + rec["b_hh"]
            below, cl = recurrent.cell_from_gates(cfg.network, gx, gh, h[layer], c[layer])
            new_h.append(below)
            new_c.append(cl)
        h, c = jnp.stack(new_h), jnp.stack(new_c)
    x_b, _ = cfg.coupling_transformer.generate(z_b, below @ w["out"]["w"] + w["out"]["b"])
    x = jnp.concatenate([z_a, x_b], axis=-1) @ w["inverse"]
    x, _ = ActNorm(cfg.pose_dim).forward(w["actnorm"], x)
    return x, (h, c)


def generate(cfg, params, cond, z, h, c, plan: GenerationPlan):
    """Poses ``(batch, D)`` from latents ``z`` given ``cond_t`` ``(batch, cond_dim)`` and the conditioner states
    ``h``, ``c`` (``StreamState``'s); returns ``(pose, h, c)``.

    The flow steps run from K-1 down to 0 and each needs the previous one's output, but a frame's
    conditioning projection and every recurrent layer's ``h_{t-1} @ w_hh`` do not. For batches up to
    ``HOIST_MAX_BATCH`` they are computed for all K steps before the loop (one product with the side-by-side
    conditioning weights, one batched product over the ``w_hh`` stacks); larger batches compute them per step
    inside the loop. Inside the loop, step k's weights are its own arrays from the plan, chosen by
    ``lax.switch`` (no per-step copy of a slice of a stacked weight).
    """
    net, _ = _network(params)
    b, k_steps = cond.shape[0], cfg.flow_steps
    gh = net[0]["b_ih"].shape[-1]
    small = b <= HOIST_MAX_BATCH
    cond_proj, rec_proj = None, None
    if small:
        cond_proj = jnp.swapaxes((cond @ plan.cond_weights).reshape(b, k_steps, gh), 0, 1)  # (K, batch, G*H)
    if small and cfg.network in ("lstm", "gru"):
        rec_proj = jnp.stack([jnp.einsum("kbh,khg->kbg", h[:, layer], p["w_hh"]) + recurrent_bias(p)[:, None, :]
                              for layer, p in enumerate(net)], axis=1)  # (K, layers, batch, G*H)
    branches = [lambda *a, w=w: generate_step(cfg, w, *a) for w in plan.steps]

    def body(z, xs):
        k, c_proj, r_proj, h, c = xs
        return lax.switch(k, branches, z, cond, c_proj, r_proj, h, c)

    xs = (jnp.arange(k_steps), cond_proj, rec_proj, h, c)
    pose, (h, c) = lax.scan(body, z, xs, reverse=True)
    return pose, h, c
