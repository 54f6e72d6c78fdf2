"""The maps between MoGlow's flow and the pose: the foot carry (:mod:`.foot_carry`) and the bone carry
(:mod:`.bone_carry`), in the order the likelihood and the generation apply them."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .moglow_config import MoGlowConfig

Array = jax.Array


def _after(cfg: MoGlowConfig) -> bool:
    return cfg.bone_carry is not None and cfg.bone_carry.order == "after_foot_carry"


def carry_normalise(cfg: MoGlowConfig, x: Array, cond: Array) -> tuple[Array, Array]:
    """What the flow models of the pose ``x``, and the carries' log-determinant per frame: the foot carry's
    ``(x - mu) / sigma`` (:mod:`.foot_carry`, adding ``-sum(log sigma)``) and the bone carry's normalising map
    (:mod:`.bone_carry`), the bone carry first where it comes after the foot carry in the generative direction
    (``order="after_foot_carry"``); ``(x, 0)`` for a model without either. The foot carry reads only the contacts
    of ``x``, which the bone carry passes unchanged."""
    log_det = jnp.zeros((), x.dtype)
    if _after(cfg):
        x, log_det = cfg.bone_carry.normalise(x)
    if cfg.carry is not None:
        mu, log_sigma = cfg.carry.affine(cond, cfg.pose_dim, cfg.tau, cfg.control_dim, x)
        x, log_det = (x - mu) * jnp.exp(-log_sigma), log_det - jnp.sum(log_sigma, axis=-1)
    if cfg.bone_carry is None or _after(cfg):
        return x, log_det
    x, bone_log_det = cfg.bone_carry.normalise(x)
    return x, log_det + bone_log_det


def carry_generate(cfg: MoGlowConfig, y: Array, cond: Array) -> Array:
    """The pose from the flow's output ``y`` (the inverse of :func:`carry_normalise`): the bone carry's generative
    map and the foot carry's ``mu + sigma * y``, in the bone carry's ``order``."""
    if cfg.bone_carry is not None and not _after(cfg):
        y = cfg.bone_carry.generate(y)
    if cfg.carry is not None:
        mu, log_sigma = cfg.carry.affine(cond, cfg.pose_dim, cfg.tau, cfg.control_dim, y)
        y = mu + jnp.exp(log_sigma) * y
    return cfg.bone_carry.generate(y) if _after(cfg) else y
