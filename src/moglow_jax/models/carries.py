"""The maps between MoGlow's flow and the pose: the foot carry (:mod:`.foot_carry`) and the bone carry
(:mod:`.bone_carry`), in the order the likelihood and the generation apply them."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .moglow_config import MoGlowConfig

Array = jax.Array


def carry_normalise(cfg: MoGlowConfig, x: Array, cond: Array) -> tuple[Array, Array]:
    """What the flow models of the pose ``x``, and the carries' log-determinant per frame: the foot carry's
    ``(x - mu) / sigma`` (:mod:`.foot_carry`, adding ``-sum(log sigma)``), then the bone carry's normalising map
    (:mod:`.bone_carry`); ``(x, 0)`` for a model without either."""
    log_det = jnp.zeros((), x.dtype)
    if cfg.carry is not None:
        mu, log_sigma = cfg.carry.affine(cond, cfg.pose_dim, cfg.tau, cfg.control_dim, x)
        x, log_det = (x - mu) * jnp.exp(-log_sigma), -jnp.sum(log_sigma, axis=-1)
    if cfg.bone_carry is None:
        return x, log_det
    x, bone_log_det = cfg.bone_carry.normalise(x)
    return x, log_det + bone_log_det


def carry_generate(cfg: MoGlowConfig, y: Array, cond: Array) -> Array:
    """The pose from the flow's output ``y`` (the inverse of :func:`carry_normalise`): the bone carry's generative
    map, then the foot carry's ``mu + sigma * y``."""
    if cfg.bone_carry is not None:
        y = cfg.bone_carry.generate(y)
    if cfg.carry is None:
        return y
    mu, log_sigma = cfg.carry.affine(cond, cfg.pose_dim, cfg.tau, cfg.control_dim, y)
    return mu + jnp.exp(log_sigma) * y
