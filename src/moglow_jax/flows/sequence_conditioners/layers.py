"""What the built-in sequence conditioners share: PyTorch-style layer initialisation, the first layer's input
projection (with the reverse-mode rules that keep training fast), the zero-initialised output layer, and the
one-frame layout that :meth:`prepare` builds (:class:`PreparedNetwork`).

Weights are stored transposed (``x @ w_ih``, not ``w_ih @ x``), so PyTorch's weights load one to one.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..base import Array, Params


def init_layers(key: Array, in_dim: int, hidden: int, layers: int, gates: int, recurrent: bool, two_biases: bool,
                dtype) -> list[dict]:
    """``layers`` dense (or recurrent) layers, PyTorch's uniform(-1/sqrt(H), 1/sqrt(H)) init: ``w_ih``
    ``(in, gates*H)`` and ``b_ih`` per layer, plus ``w_hh`` ``(H, gates*H)`` (and ``b_hh`` with ``two_biases``) when
    ``recurrent``."""
    bound = 1.0 / jnp.sqrt(hidden)
    out = []
    for layer, k in enumerate(jax.random.split(key, layers)):
        d = in_dim if layer == 0 else hidden
        k1, k2, k3, k4 = jax.random.split(k, 4)
        u = lambda kk, shape: jax.random.uniform(kk, shape, dtype, -bound, bound)
        p = {"w_ih": u(k1, (d, gates * hidden)), "b_ih": u(k3, (gates * hidden,))}
        if recurrent:
            p["w_hh"] = u(k2, (hidden, gates * hidden))
            if two_biases:
                p["b_hh"] = u(k4, (gates * hidden,))
        out.append(p)
    return out


def zero_output(hidden: int, out_dim: int, dtype) -> dict:
    """The output layer, zero-initialised so that a fresh coupling is a fixed per-channel map."""
    return {"w": jnp.zeros((hidden, out_dim), dtype), "b": jnp.zeros((out_dim,), dtype)}


def flat_weight_gradient(x: Array, g: Array) -> Array:
    """``sum_rows x^T g`` for ``x (..., in)`` and ``g (..., out)`` as one product on ``(rows, .)`` operands, which avoids
    XLA's transpose of the batched contraction (it first copies ``g`` transposed); timings in benchmarks/."""
    return x.reshape(-1, x.shape[-1]).T @ g.reshape(-1, g.shape[-1])


@jax.custom_vjp
def project(x: Array, w: Array) -> Array:
    """``x @ w`` over any leading axes; reverse mode gives ``dx = g @ w^T`` and ``dw`` by :func:`flat_weight_gradient`
    (the same derivatives as autodiff, to float rounding; a test pins it). No forward-mode rule."""
    return x @ w


def _project_fwd(x, w):
    return x @ w, (x, w)


def _project_bwd(res, g):
    x, w = res
    return g @ w.T, flat_weight_gradient(x, g)


project.defvjp(_project_fwd, _project_bwd)


@jax.custom_vjp
def project_data(x: Array, w: Array) -> Array:
    """``x @ w`` for data ``x`` that takes no gradient (controls, past poses): reverse mode gives only ``dw`` (by
    :func:`flat_weight_gradient`); the cotangent of ``x`` is zero by definition, as if ``x`` were wrapped in
    ``lax.stop_gradient``, so no ``g @ w^T`` is ever formed. No forward-mode rule."""
    return x @ w


def _project_data_bwd(res, g):
    x, w = res
    return jnp.zeros_like(x), flat_weight_gradient(x, g)


project_data.defvjp(_project_fwd, _project_data_bwd)  # the same forward rule as project


def first_projection(layer: dict, inputs: Array, context: Array | None, fused: bool = False,
                     context_is_data: bool = False) -> Array:
    """The first layer's input projection ``concat(inputs, context) @ w_ih + b_ih``, without the concatenation.

    ``fused``: the products take :func:`project`'s reverse-mode rule, and with ``context_is_data`` the context's
    takes :func:`project_data`'s (weight gradient only)."""
    w, d = layer["w_ih"], inputs.shape[-1]
    if not fused:
        out = inputs @ w[:d] + layer["b_ih"]
        return out if context is None else out + context @ w[d:]
    out = project(inputs, w[:d]) + layer["b_ih"]
    if context is None:
        return out
    return out + (project_data if context_is_data else project)(context, w[d:])


class PreparedNetwork(NamedTuple):
    """A conditioner's parameters laid out for its one-frame pass (its ``prepare``): the first layer's weights split
    into the rows for the inputs and for the context, the layers above (conditioner-specific dicts, biases filled
    in) and the output layer."""

    inputs: Array
    context: Array
    bias: Array
    layers: tuple
    out_w: Array
    out_b: Array


def prepare_network(params: Params, in_dim: int, layers: tuple) -> PreparedNetwork:
    """:class:`PreparedNetwork` from ``{"net": [...], "out": {...}}`` and the conditioner's own ``layers`` layout."""
    first = params["net"][0]
    return PreparedNetwork(first["w_ih"][:in_dim], first["w_ih"][in_dim:], first["b_ih"], layers,
                           params["out"]["w"], params["out"]["b"])


def as_prepared(conditioner, params, inputs: Array) -> PreparedNetwork:
    """``params`` if already prepared, else ``conditioner.prepare(params, in_dim)``."""
    return params if isinstance(params, PreparedNetwork) else conditioner.prepare(params, inputs.shape[-1])


def context_projection(p: PreparedNetwork, context: Array | None) -> Array:
    """The first-layer projection's share that does not depend on the inputs: ``context_t @ w_context + b_ih``,
    ``(batch, G*H)`` (the bias alone without a context)."""
    return p.bias if context is None else context.reshape(-1, context.shape[-1]) @ p.context + p.bias


def frame_projection(p: PreparedNetwork, inputs: Array, context_share: Array) -> Array:
    """One frame's first-layer projection from the prepared layout and its :func:`context_projection`, folded to
    ``(batch, G*H)``."""
    return inputs.reshape(-1, inputs.shape[-1]) @ p.inputs + context_share


def fold(gx: Array, time_major: bool) -> Array:
    """The networks take one batch axis: any others are folded into it (a reshape, no copy)."""
    return gx.reshape(gx.shape[:1] + (-1, gx.shape[-1])) if time_major else gx.reshape((-1,) + gx.shape[-2:])


def output(top: Array, lead: tuple[int, ...], w: Array, b: Array) -> Array:
    """The zero-initialised output layer ``top @ w + b`` on the top layer's activations, unfolded to the ``lead``
    axes (``w``, ``b``: a conditioner's ``params["out"]``, or its prepared ``out_w``, ``out_b``)."""
    out = top @ w + b
    return out.reshape(lead + out.shape[-1:])


def check_sizes(name: str, hidden: int, layers: int | None = None) -> None:
    if hidden < 1 or (layers is not None and layers < 1):
        raise ValueError(f"{name}: hidden and layers must be >= 1, got hidden={hidden}, layers={layers}")
