"""Base distributions of a flow: the latent density ``p_Z`` that the flow pushes forward.

A base is a frozen dataclass over ``D``-dimensional latents (``D`` the last axis, every other axis a batch):

* ``log_prob(z) -> batch``: ``log p_Z(z)`` in nats;
* ``sample(key, shape, dtype, temperature=1.0) -> shape``: ``z = temperature * u``, ``u ~ p_Z``, ``shape`` ending in ``D``.

Temperature scales the latent for every base (``temperature`` 0 gives the mode, 0). For the standard normal it is
sampling ``N(0, temperature^2 I)``, Glow's temperature; for the Student-t it is the same scaling of a Student-t
draw, which keeps its degrees of freedom (the tails' weight) and shrinks its spread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln

from .base import Array, standard_normal_log_prob


@runtime_checkable
class BaseDistribution(Protocol):
    """Structural type of a base distribution (see the module docstring)."""

    def log_prob(self, z: Array) -> Array: ...

    def sample(self, key: Array, shape: tuple[int, ...], dtype=jnp.float32, temperature=1.0) -> Array: ...


@dataclass(frozen=True)
class StandardNormal:
    """``N(0, I)``: ``log p(z) = -|z|^2 / 2 - D/2 log(2 pi)``."""

    def log_prob(self, z: Array) -> Array:
        return standard_normal_log_prob(z)

    def sample(self, key: Array, shape: tuple[int, ...], dtype=jnp.float32, temperature=1.0) -> Array:
        return jax.random.normal(key, tuple(shape), dtype) * temperature


@dataclass(frozen=True)
class StudentT:
    """The multivariate Student-t with ``df`` degrees of freedom, location 0 and identity scale (the base of
    Alexanderson & Henter's *Studentising flows*, 2020): one shared scale mixture over the ``D`` channels,

        log p(z) = lgamma((df + D) / 2) - lgamma(df / 2) - D/2 log(df pi) - (df + D)/2 log(1 + |z|^2 / df).

    A draw is ``g * sqrt(df / u)``, ``g ~ N(0, I)``, ``u ~ chi^2(df)``. Heavier tails than the normal (which it
    tends to as ``df`` grows): an outlying frame costs the likelihood logarithmically, not quadratically.
    """

    df: float

    def __post_init__(self):
        if not (isinstance(self.df, (int, float)) and math.isfinite(self.df) and self.df > 0):
            raise ValueError(f"StudentT: df (degrees of freedom) must be a finite number > 0, got {self.df!r}")

    def log_prob(self, z: Array) -> Array:
        d, nu = z.shape[-1], jnp.asarray(self.df, z.dtype)
        norm = gammaln((nu + d) / 2) - gammaln(nu / 2) - d / 2 * jnp.log(nu * jnp.pi)
        return norm - (nu + d) / 2 * jnp.log1p(jnp.sum(z**2, axis=-1) / nu)

    def sample(self, key: Array, shape: tuple[int, ...], dtype=jnp.float32, temperature=1.0) -> Array:
        shape = tuple(shape)
        k_g, k_u = jax.random.split(key)
        g = jax.random.normal(k_g, shape, dtype)
        u = 2.0 * jax.random.gamma(k_u, jnp.asarray(self.df / 2, dtype), shape[:-1] + (1,), dtype)
        u = jnp.maximum(u, jnp.finfo(dtype).tiny)  # a draw of exactly 0 would make temperature 0 give 0 * inf
        return g * jnp.sqrt(self.df / u) * temperature


def base_distribution(name: str, df: float | None = None) -> BaseDistribution:
    """A base by name: ``"normal"`` (no ``df``) or ``"student_t"`` (``df`` > 0)."""
    if name == "normal":
        if df is not None:
            raise ValueError(f"base 'normal' takes no degrees of freedom, got base_df={df}")
        return StandardNormal()
    if name == "student_t":
        if df is None:
            raise ValueError("base 'student_t' needs its degrees of freedom: base_df > 0")
        return StudentT(float(df))
    raise ValueError(f"base must be 'normal' or 'student_t', got {name!r}")
