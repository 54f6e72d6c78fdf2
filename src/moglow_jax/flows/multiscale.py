"""Multi-scale flows over a whole sequence (Glow's multi-scale architecture along time): squeeze, split and a
learned conditional prior, and :class:`MultiScale`, which composes them with one flow per level.

Sequences are ``batch + (T, D)`` (time on the second-to-last axis) with a context ``batch + (T, C)``. In the
normalising direction, level ``l`` runs its flow over ``(T_l, D_l)``, then (except at the last level) factors the
first ``split_l`` channels out to its prior, conditioned on the remaining channels and the context, and squeezes
the rest and the context: ``(T_l, D_l - split_l) -> (T_l / 2, 2 (D_l - split_l))``. The last level's prior takes
all of its channels, conditioned on the context alone. Each prior standardises its part,
``eps = (z - mean) * exp(-log_scale)``, so that::

    log p(x | c) = sum over levels of log N(eps_l; 0, I) + log_det

with ``log_det`` the flows' log-determinants plus each prior's ``-sum(log_scale)`` (exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .base import Array, Bijector, Params, check_input, check_params


def squeeze(x: Array) -> Array:
    """``batch + (T, D) -> batch + (T/2, 2D)``: frames ``2i`` and ``2i+1`` side by side."""
    *batch, t, d = x.shape
    return x.reshape(tuple(batch) + (t // 2, 2 * d))


def unsqueeze(x: Array) -> Array:
    """The inverse of :func:`squeeze`."""
    *batch, t, d = x.shape
    return x.reshape(tuple(batch) + (2 * t, d // 2))


def temporal_features(x: Array) -> Array:
    """Frames ``t-1, t, t+1`` side by side along the channels (zeros beyond the ends): ``batch + (T, 3D)``."""
    pad = [(0, 0)] * (x.ndim - 2) + [(1, 1), (0, 0)]
    p = jnp.pad(x, pad)
    return jnp.concatenate([p[..., :-2, :], p[..., 1:-1, :], p[..., 2:, :]], axis=-1)


@dataclass(frozen=True)
class LearnedPrior:
    """Glow's learned prior as a conditional affine bijector over a sequence: ``[mean, raw] = conv3(context)``
    (a zero-initialised width-3 convolution over time: frames ``t-1, t, t+1`` of the context), log-scale
    ``clamp * tanh(raw / clamp)`` (``clamp=0``: ``raw`` itself).

    Normalising: ``eps = (z - mean) * exp(-log_scale)``, ``log_det = -sum(log_scale)`` per frame.
    Generative: ``z = eps * exp(log_scale) + mean``, ``log_det = sum(log_scale)``. A fresh prior is ``N(0, I)``.
    """

    dim: int
    context_dim: int
    clamp: float = 0.0

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        x = check_input("LearnedPrior.init", x, self.dim)
        return {"w": jnp.zeros((3 * self.context_dim, 2 * self.dim), x.dtype), "b": jnp.zeros((2 * self.dim,), x.dtype)}

    def mean_log_scale(self, params: Params, context: Array) -> tuple[Array, Array]:
        out = temporal_features(context) @ params["w"] + params["b"]
        mean, log_scale = out[..., 0::2], out[..., 1::2]
        if self.clamp:
            log_scale = self.clamp * jnp.tanh(log_scale / self.clamp)
        return mean, log_scale

    def inverse(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        check_params("LearnedPrior.inverse", self, params, z)
        mean, log_scale = self.mean_log_scale(params, context)
        return (z - mean) * jnp.exp(-log_scale), -jnp.sum(log_scale, axis=-1)

    def forward(self, params: Params, eps: Array, context: Array | None = None) -> tuple[Array, Array]:
        check_params("LearnedPrior.forward", self, params, eps)
        mean, log_scale = self.mean_log_scale(params, context)
        return eps * jnp.exp(log_scale) + mean, jnp.sum(log_scale, axis=-1)


@dataclass(frozen=True)
class Level:
    """One scale: ``flow`` over ``(T_l, D_l)``, then ``split`` channels to ``prior`` (0 at the last level, whose
    prior takes every channel)."""

    flow: Bijector
    prior: LearnedPrior
    split: int = 0


@dataclass(frozen=True)
class MultiScale:
    """Levels in the normalising order (see the module docstring). Parameters: one ``{"steps", "prior"}`` dict per
    level. ``inverse`` gives the standardised latents (one array per level) and ``log_det`` ``batch``;
    ``forward`` maps such latents back."""

    levels: tuple[Level, ...]

    def _prior_context(self, level: Level, rest: Array, context: Array) -> Array:
        return jnp.concatenate([rest, context], axis=-1) if level.split else context

    def init(self, key: Array, x: Array, context: Array) -> list[Params]:
        params = []
        for level, k in zip(self.levels, jax.random.split(key, len(self.levels))):
            k_flow, k_prior = jax.random.split(k)
            steps = level.flow.init(k_flow, x, context)
            x, _ = level.flow.inverse(steps, x, context)
            part, rest = (x[..., : level.split], x[..., level.split :]) if level.split else (x, x[..., :0])
            prior = level.prior.init(k_prior, part, self._prior_context(level, rest, context))
            params.append({"steps": steps, "prior": prior})
            x, context = squeeze(rest), squeeze(context)
        return params

    def inverse(self, params: list[Params], x: Array, context: Array) -> tuple[list[Array], Array]:
        eps, log_det = [], jnp.zeros(x.shape[:-2], x.dtype)
        for level, p in zip(self.levels, params):
            x, ld = level.flow.inverse(p["steps"], x, context)
            part, rest = (x[..., : level.split], x[..., level.split :]) if level.split else (x, None)
            e, ld_prior = level.prior.inverse(p["prior"], part, self._prior_context(level, rest, context))
            eps.append(e)
            log_det = log_det + jnp.sum(ld, axis=-1) + jnp.sum(ld_prior, axis=-1)
            if level.split:
                x, context = squeeze(rest), squeeze(context)
        return eps, log_det

    def forward(self, params: list[Params], eps: list[Array], context: Array) -> Array:
        contexts = [context]
        for _ in self.levels[1:]:
            contexts.append(squeeze(contexts[-1]))
        x = None
        for level, p, e, c in reversed(list(zip(self.levels, params, eps, contexts))):
            rest = unsqueeze(x) if level.split else None
            part, _ = level.prior.forward(p["prior"], e, self._prior_context(level, rest, c))
            x = jnp.concatenate([part, rest], axis=-1) if level.split else part
            x, _ = level.flow.forward(p["steps"], x, c)
        return x
