"""The bijector contract.

A bijector is an immutable (frozen dataclass) object that holds *static configuration only*
(sizes, options). Its parameters live in a separate pytree, so every function is pure and works
under ``jit``, ``grad`` and ``vmap``.

Directions follow the paper and distrax/TFP:

* ``forward(params, z, context=None) -> (x, log_det)`` is the **generative** direction,
  latent ``z`` to data ``x = f(z)``; ``log_det = log|det df/dz|``.
* ``inverse(params, x, context=None) -> (z, log_det)`` is the **normalising** direction,
  ``z = f^{-1}(x)``; ``log_det = log|det df^{-1}/dx|``.

At corresponding points the two log-determinants are negatives of each other, and the
change of variables gives the exact density ``log p(x) = log p_Z(f^{-1}(x)) + inverse log_det``.

* ``init(key, x, context=None) -> params`` builds the parameter pytree. Layers that need it
  (ActNorm) initialise from the data-side batch ``x``; there are no "initialised" flags.

Shapes: ``x`` and ``z`` are ``batch_shape + (dim,)``; ``context`` is ``batch_shape + (context_dim,)``
(or broadcastable to it); ``log_det`` is ``batch_shape``. Bad shapes or dtypes raise ``ValueError``
naming the layer and the expected shape, at trace time.

Sequences (:mod:`moglow_jax.flows.sequence`): with ``x`` of shape ``batch_shape + (T, dim)`` and a context
``batch_shape + (T, context_dim)``, ``forward`` and ``inverse`` are whole-sequence passes with a per-frame
``log_det`` of shape ``batch_shape + (T,)``; a bijector whose conditioner carries state over time adds
``init_state``, ``inverse_step`` and ``forward_step`` (one frame, explicit state). Stateless bijectors are
sequence bijectors as they are.

Frozen parameters: a few layers carry non-trainable arrays in their pytree (the LU layer's
permutation matrix and signs). They are float arrays wrapped in ``lax.stop_gradient`` inside the layer,
so their gradient is exactly zero and Adam leaves them unchanged; their names are in
:data:`FROZEN_KEYS` (use :func:`trainable_mask` with ``optax.masked`` for weight decay).
"""

from __future__ import annotations

import functools
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

Params = Any
Array = jax.Array

#: Pytree keys of non-trainable arrays (their gradient is zero by construction).
FROZEN_KEYS = frozenset({"permutation", "sign"})


@runtime_checkable
class Bijector(Protocol):
    """Structural type of every bijector in :mod:`moglow_jax.flows`."""

    dim: int

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params: ...

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]: ...

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]: ...


def check_input(layer: str, x: Any, dim: int, name: str = "input") -> Array:
    """Validate ``x`` as ``batch_shape + (dim,)`` floats; return it as an array."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(f"{layer}: {name} must be a floating-point array, got dtype {x.dtype}")
    if x.ndim < 1 or x.shape[-1] != dim:
        raise ValueError(
            f"{layer}: {name} must have shape batch_shape + ({dim},), got shape {tuple(x.shape)}"
        )
    return x


def check_context(layer: str, context: Any, context_dim: int, batch_shape: tuple[int, ...]) -> Array | None:
    """Validate a context of shape ``batch_shape + (context_dim,)`` (broadcastable); ``context_dim == 0`` means none."""
    if context_dim == 0:
        if context is not None:
            raise ValueError(f"{layer}: takes no context (context_dim=0), but a context was given")
        return None
    if context is None:
        raise ValueError(f"{layer}: needs a context of shape batch_shape + ({context_dim},), got None")
    context = jnp.asarray(context)
    if not jnp.issubdtype(context.dtype, jnp.floating):
        raise ValueError(f"{layer}: context must be a floating-point array, got dtype {context.dtype}")
    if context.ndim < 1 or context.shape[-1] != context_dim:
        raise ValueError(
            f"{layer}: context must have shape batch_shape + ({context_dim},), got shape {tuple(context.shape)}"
        )
    try:
        if np.broadcast_shapes(context.shape[:-1], batch_shape) != tuple(batch_shape):
            raise ValueError
    except ValueError:
        raise ValueError(
            f"{layer}: context batch shape {tuple(context.shape[:-1])} does not broadcast to the input's "
            f"batch shape {batch_shape}"
        ) from None
    return jnp.broadcast_to(context, batch_shape + (context_dim,))


def check_params_dtype(layer: str, params: Params, x: Array) -> None:
    """Parameters and input must share one floating dtype (mixed float32/float64 would fail inside ``lax.scan``
    with a carry-type error, or silently compute in the wider one)."""
    dtypes = {leaf.dtype for leaf in jax.tree_util.tree_leaves(params)
              if hasattr(leaf, "dtype") and jnp.issubdtype(leaf.dtype, jnp.floating)}
    if dtypes and dtypes != {x.dtype}:
        raise ValueError(f"{layer}: parameters are {'/'.join(sorted(str(d) for d in dtypes))} but the input is "
                         f"{x.dtype}; cast one to the other (jax.tree_util.tree_map(lambda a: a.astype(...), params))")


def _expected_params_uncached(bijector, dtype):
    context_dim = getattr(bijector, "context_dim", 0) or 0
    x = jax.ShapeDtypeStruct((2, bijector.dim), dtype)
    context = jax.ShapeDtypeStruct((2, context_dim), dtype) if context_dim else None
    return jax.eval_shape(lambda x, c: bijector.init(jax.random.PRNGKey(0), x, c), x, context)


_expected_params_cached = functools.lru_cache(maxsize=256)(_expected_params_uncached)


def _path_name(path) -> str:
    return "/".join(str(getattr(p, "key", getattr(p, "idx", p))) for p in path) or "(the whole pytree)"


def check_params(layer: str, bijector, params: Params, x: Array) -> None:
    """``params`` must have the structure and the shapes that ``bijector.init`` makes (for inputs of ``x``'s dtype):
    a ``ValueError`` naming ``layer``, the parameter and both shapes, rather than a broadcasting error from inside
    the computation. Shapes are traced once per bijector and dtype (every call when the bijector cannot be hashed)."""
    try:
        expected = _expected_params_cached(bijector, jnp.dtype(x.dtype))
    except TypeError:
        expected = _expected_params_uncached(bijector, jnp.dtype(x.dtype))
    want = dict(jax.tree_util.tree_flatten_with_path(expected)[0])
    try:
        got = dict(jax.tree_util.tree_flatten_with_path(params)[0])
    except Exception:  # pragma: no cover - a pytree always flattens
        got = {}
    if set(got) != set(want):
        missing = sorted(_path_name(k) for k in set(want) - set(got))
        extra = sorted(_path_name(k) for k in set(got) - set(want))
        raise ValueError(f"{layer} (dim={bijector.dim}): the parameters do not belong to this layer: missing "
                         f"{missing or 'none'}, unexpected {extra or 'none'}")
    for path, leaf in got.items():
        shape = tuple(getattr(leaf, "shape", ()))
        if shape != tuple(want[path].shape):
            raise ValueError(f"{layer} (dim={bijector.dim}): parameter '{_path_name(path)}' has shape {shape}, the "
                             f"layer expects {tuple(want[path].shape)} (parameters of another layer or size?)")


def check_params_alone(layer: str, bijector, params: Params) -> None:
    """:func:`check_params` where no input is at hand (``prepare``): the dtype is the parameters' floating one."""
    floats = [leaf.dtype for leaf in jax.tree_util.tree_leaves(params)
              if hasattr(leaf, "dtype") and jnp.issubdtype(leaf.dtype, jnp.floating)]
    check_params(layer, bijector, params, jax.ShapeDtypeStruct((1, bijector.dim), floats[0] if floats else jnp.float32))


def sum_last(v: Array, batch_shape: tuple[int, ...]) -> Array:
    """Sum per-channel log-scales to a ``batch_shape`` log-determinant."""
    return jnp.broadcast_to(jnp.sum(v, axis=-1), batch_shape)


def trainable_mask(params: Params) -> Params:
    """Pytree of bools, False at frozen leaves (see :data:`FROZEN_KEYS`), for ``optax.masked``."""

    def mark(path, _):
        return not any(getattr(p, "key", None) in FROZEN_KEYS for p in path)

    return jax.tree_util.tree_map_with_path(mark, params)


def standard_normal_log_prob(z: Array) -> Array:
    """``sum_i log N(z_i; 0, 1)`` over the last axis."""
    return -0.5 * jnp.sum(z**2, axis=-1) - 0.5 * z.shape[-1] * jnp.log(2.0 * jnp.pi).astype(z.dtype)


def log_prob(flow: Bijector, params: Params, x: Array, context: Array | None = None, base=None) -> Array:
    """Exact ``log p(x) = log p_Z(f^{-1}(x)) + log|det df^{-1}/dx|`` under ``flow``; ``base``: the latent
    distribution (:mod:`.distributions`), None for the standard normal."""
    z, log_det = flow.inverse(params, x, context)
    return (standard_normal_log_prob(z) if base is None else base.log_prob(z)) + log_det
