"""Expose our bijectors and flows to distrax.

``to_distrax(b, params, context)`` is a ``distrax.Bijector`` whose ``forward`` is our generative
``forward`` (distrax's convention too), and ``as_distribution(flow, params, context)`` is
``distrax.Transformed(N(0, I), flow)``, so ``log_prob(x) = log N(f^{-1}(x)) + log|det df^{-1}/dx|``
and ``sample`` draws ``z ~ N(0, I)`` and returns ``f(z)``.
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)  # TFP, under distrax, warns at import
    import distrax

from .base import Array, Bijector, Params, log_prob, standard_normal_log_prob  # noqa: F401  (re-exported)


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


def as_distribution(flow: Bijector, params: Params, context: Array | None = None, dtype=jnp.float32) -> distrax.Transformed:
    """The flow pushed forward from a standard normal base of dimension ``flow.dim``."""
    base = distrax.MultivariateNormalDiag(jnp.zeros(flow.dim, dtype), jnp.ones(flow.dim, dtype))
    return distrax.Transformed(base, to_distrax(flow, params, context))
