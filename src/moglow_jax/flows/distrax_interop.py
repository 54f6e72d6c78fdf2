"""Expose our bijectors and flows to distrax.

``to_distrax(b, params, context)`` is a ``distrax.Bijector`` whose ``forward`` is our generative
``forward`` (distrax's convention too), and ``as_distribution(flow, params, context, base=...)`` is the flow pushed
forward from its base (:mod:`.distributions`; the standard normal by default) as a ``distrax.Distribution``, so
``log_prob(x) = log p_Z(f^{-1}(x)) + log|det df^{-1}/dx|`` and ``sample`` draws ``z ~ p_Z`` and returns ``f(z)``.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)  # TFP, under distrax, warns at import
    import distrax

from .base import Array, Bijector, Params, log_prob, standard_normal_log_prob  # noqa: F401  (re-exported)
from .distributions import StandardNormal


class DistraxBijector(distrax.Bijector):
    """A moglow-jax bijector with fixed parameters (and context) as a ``distrax.Bijector``."""

    def __init__(self, bijector: Bijector, params: Params, context: Array | None = None):
        super().__init__(event_ndims_in=1)
        self._bijector = bijector
        self._params = params
        self._context = context

    def forward_and_log_det(self, x: Array) -> tuple[Array, Array]:
        return self._bijector.forward(self._params, x, self._context)

    def inverse_and_log_det(self, y: Array) -> tuple[Array, Array]:
        return self._bijector.inverse(self._params, y, self._context)


def to_distrax(bijector: Bijector, params: Params, context: Array | None = None) -> DistraxBijector:
    return DistraxBijector(bijector, params, context)


class FlowDistribution(distrax.Distribution):
    """``x = f(z)``, ``z ~ p_Z`` (``base``, default ``N(0, I)``): a flow with fixed parameters (and context) as a
    distrax distribution.

    ``event_shape`` is ``(flow.dim,)``; ``batch_shape`` is the context's batch shape (``()`` without a context), so
    ``sample(seed=key, sample_shape=n)`` has shape ``(n,) + batch_shape + (dim,)`` and ``log_prob(x)`` takes
    ``x`` of shape ``sample_shape + batch_shape + (dim,)``. ``dtype`` is the parameters' floating dtype.
    """

    def __init__(self, flow: Bijector, params: Params, context: Array | None = None, dtype=None, base=None):
        self._flow, self._params, self._base = flow, params, base or StandardNormal()
        self._context = None if context is None else jnp.asarray(context)
        if dtype is None:
            floats = [a.dtype for a in jax.tree_util.tree_leaves(params) if jnp.issubdtype(a.dtype, jnp.floating)]
            dtype = floats[0] if floats else jnp.float32
        self._dtype = jnp.dtype(dtype)

    @property
    def event_shape(self) -> tuple[int, ...]:
        return (self._flow.dim,)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return () if self._context is None else tuple(self._context.shape[:-1])

    @property
    def dtype(self):
        return self._dtype

    def _context_for(self, shape: tuple[int, ...]):
        if self._context is None:
            return None
        return jnp.broadcast_to(self._context, shape + self._context.shape[-1:])

    def _sample_n(self, key, n: int) -> Array:
        z = self._base.sample(key, (n,) + self.batch_shape + self.event_shape, self._dtype)
        return self._flow.forward(self._params, z, self._context_for(z.shape[:-1]))[0]

    def log_prob(self, value: Array) -> Array:
        value = jnp.asarray(value, self._dtype)
        return log_prob(self._flow, self._params, value, self._context_for(value.shape[:-1]), self._base)


def as_distribution(flow: Bijector, params: Params, context: Array | None = None, dtype=None,
                    base=None) -> FlowDistribution:
    """The flow pushed forward from ``base`` (:mod:`.distributions`; None: the standard normal) of dimension
    ``flow.dim``, as a complete distrax distribution (:class:`FlowDistribution`); ``dtype`` defaults to the
    parameters' dtype."""
    return FlowDistribution(flow, params, context, dtype, base)
