"""Activation normalisation (Glow): a per-channel affine map initialised from data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from .base import Array, Params, check_input, check_params, sum_last


@dataclass(frozen=True)
class ActNorm:
    """Per-channel bias and log-scale.

    Normalising direction: ``z = (x + bias) * exp(logs)``, ``log_det = sum(logs)``.
    Generative direction: ``x = z * exp(-logs) - bias``, ``log_det = -sum(logs)``.

    ``init`` sets ``bias = -mean(x)`` and ``logs = -log(std(x) + eps)`` over all batch axes, so that the
    normalised batch has zero mean and unit variance per channel (``eps`` guards constant channels).
    """

    dim: int
    eps: float = 1e-6

    needs_key: ClassVar[bool] = False  # initialised from the data alone

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        del key, context
        x = check_input("ActNorm.init", x, self.dim)
        flat = x.reshape(-1, self.dim)
        if flat.shape[0] < 2:
            raise ValueError(f"ActNorm.init: needs at least two examples to set a mean and a scale from, got "
                             f"input of shape {tuple(x.shape)}")
        if not isinstance(flat, jax.core.Tracer) and not bool(jnp.all(jnp.isfinite(flat))):
            raise ValueError("ActNorm.init: the initialisation batch holds NaN or infinite values")
        mean = jnp.mean(flat, axis=0)
        std = jnp.std(flat, axis=0)
        return {"bias": -mean, "logs": -jnp.log(std + self.eps)}

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("ActNorm.inverse", x, self.dim)
        check_params("ActNorm.inverse", self, params, x)
        z = (x + params["bias"]) * jnp.exp(params["logs"])
        return z, sum_last(params["logs"], x.shape[:-1])

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        z = check_input("ActNorm.forward", z, self.dim)
        check_params("ActNorm.forward", self, params, z)
        x = z * jnp.exp(-params["logs"]) - params["bias"]
        return x, sum_last(-params["logs"], z.shape[:-1])
