"""Invertible linear maps over channels: Glow's LU-parametrised layer and a full-matrix reference."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import solve_triangular

from . import sequence
from .base import Array, Params, check_input, check_params, check_params_alone


def random_rotation(key: Array, dim: int, dtype=jnp.float32) -> Array:
    """A Haar-random orthogonal matrix (QR of a Gaussian matrix with the sign of R's diagonal fixed)."""
    q, r = jnp.linalg.qr(jax.random.normal(key, (dim, dim), dtype=dtype))
    return q * jnp.sign(jnp.diag(r))[None, :]


def _apply_right(matrix: Array, x: Array) -> Array:
    """``matrix @ x`` for every vector of ``x`` (shape ``batch + (D,)``)."""
    return x @ matrix.T


def _solve(matrix: Array, x: Array, lower: bool, unit_diagonal: bool) -> Array:
    """``matrix^{-1} @ x`` per vector of ``x`` by a triangular solve."""
    flat = x.reshape(-1, x.shape[-1]).T
    sol = solve_triangular(matrix, flat, lower=lower, unit_diagonal=unit_diagonal)
    return sol.T.reshape(x.shape)


@dataclass(frozen=True)
class LULinear:
    """Glow's invertible 1x1 convolution with an LU parametrisation.

    ``W = P @ L @ (U + diag(sign * exp(log_abs_s)))`` with ``P`` a fixed permutation matrix, ``L`` unit
    lower-triangular (free entries: the strict lower triangle of ``params["lower"]``), ``U`` strictly
    upper-triangular (free entries: the strict upper triangle of ``params["upper"]``) and ``sign`` fixed.

    Normalising direction: ``z = W x``, ``log_det = sum(log_abs_s)``.
    Generative direction: ``x = W^{-1} z`` by two triangular solves and a transposed permutation
    (never a general inverse), ``log_det = -sum(log_abs_s)``.

    ``init`` LU-factorises a random rotation, so a fresh layer is orthogonal (``|det W| = 1``).
    Free parameters: ``D*(D-1)`` triangle entries plus ``D`` log-scales.
    """

    dim: int

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        x = check_input("LULinear.init", x, self.dim)
        w = random_rotation(key, self.dim, x.dtype)
        p, lower, upper = jax.scipy.linalg.lu(w)
        s = jnp.diag(upper)
        return {
            "permutation": p.astype(x.dtype),
            "sign": jnp.sign(s),
            "lower": jnp.tril(lower, -1),
            "upper": jnp.triu(upper, 1),
            "log_abs_s": jnp.log(jnp.abs(s)),
        }

    def factors(self, params: Params) -> tuple[Array, Array, Array]:
        """``(P, L, U + diag(sign * exp(log_abs_s)))`` with the free entries masked in."""
        eye = jnp.eye(self.dim, dtype=params["lower"].dtype)
        p = lax.stop_gradient(params["permutation"])
        sign = lax.stop_gradient(params["sign"])
        lower = jnp.tril(params["lower"], -1) + eye
        upper = jnp.triu(params["upper"], 1) + jnp.diag(sign * jnp.exp(params["log_abs_s"]))
        return p, lower, upper

    def weight(self, params: Params) -> Array:
        """The full matrix ``W``."""
        p, lower, upper = self.factors(params)
        return p @ lower @ upper

    def prepare(self, params: Params) -> sequence.Prepared:
        """``W^T``, ``W^{-T}`` (by the layer's own triangular solves applied to the identity) and ``sum(log_abs_s)``,
        so a one-frame pass is one product: ``z = x @ W^T``, ``x = z @ W^{-T}``."""
        check_params_alone("LULinear.prepare", self, params)
        eye = jnp.eye(self.dim, dtype=params["lower"].dtype)
        return sequence.Prepared({"weight_t": self.weight(params).T, "inverse_t": self.forward(params, eye)[0],
                                  "log_det": jnp.sum(params["log_abs_s"])})

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("LULinear.inverse", x, self.dim)
        if isinstance(params, sequence.Prepared):
            return x @ params.layout["weight_t"], jnp.broadcast_to(params.layout["log_det"], x.shape[:-1])
        check_params("LULinear.inverse", self, params, x)
        z = _apply_right(self.weight(params), x)
        return z, jnp.broadcast_to(jnp.sum(params["log_abs_s"]), x.shape[:-1])

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        z = check_input("LULinear.forward", z, self.dim)
        if isinstance(params, sequence.Prepared):
            return z @ params.layout["inverse_t"], jnp.broadcast_to(-params.layout["log_det"], z.shape[:-1])
        check_params("LULinear.forward", self, params, z)
        p, lower, upper = self.factors(params)
        y = z @ p  # P^T z for every vector
        y = _solve(lower, y, lower=True, unit_diagonal=True)
        x = _solve(upper, y, lower=False, unit_diagonal=False)
        return x, jnp.broadcast_to(-jnp.sum(params["log_abs_s"]), z.shape[:-1])


@dataclass(frozen=True)
class FullLinear:
    """Reference invertible linear layer with an unconstrained matrix.

    Normalising: ``z = W x``, ``log_det = log|det W|`` (``slogdet``). Generative: ``x = solve(W, z)``.
    Slower than :class:`LULinear` (an O(D^3) factorisation per call); kept to cross-check it.
    """

    dim: int

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        x = check_input("FullLinear.init", x, self.dim)
        return {"weight": random_rotation(key, self.dim, x.dtype)}

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("FullLinear.inverse", x, self.dim)
        check_params("FullLinear.inverse", self, params, x)
        _, logdet = jnp.linalg.slogdet(params["weight"])
        return _apply_right(params["weight"], x), jnp.broadcast_to(logdet, x.shape[:-1])

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        z = check_input("FullLinear.forward", z, self.dim)
        check_params("FullLinear.forward", self, params, z)
        _, logdet = jnp.linalg.slogdet(params["weight"])
        flat = z.reshape(-1, self.dim).T
        x = jnp.linalg.solve(params["weight"], flat).T.reshape(z.shape)
        return x, jnp.broadcast_to(-logdet, z.shape[:-1])
