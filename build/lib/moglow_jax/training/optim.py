"""Optimiser: Adam with a Noam learning-rate schedule and gradient clipping by value and by global norm."""

from __future__ import annotations

import jax.numpy as jnp
import optax


def noam_schedule(peak: float, warmup: int, floor: float):
    """``lr(s) = max(floor, peak * min(s / warmup, sqrt(warmup / s)))`` for step ``s >= 1``: a linear
    warm-up to ``peak`` at ``warmup`` steps, then inverse-square-root decay, never below ``floor``."""

    def schedule(step):
        s = jnp.maximum(jnp.asarray(step, jnp.float32) + 1.0, 1.0)  # optax counts from 0
        w = jnp.maximum(float(warmup), 1.0)
        return jnp.maximum(floor, peak * jnp.minimum(s / w, jnp.sqrt(w / s)))

    return schedule


def make_optimizer(peak_lr: float, warmup: int, floor_lr: float, clip_value: float, clip_norm: float):
    """Clip each gradient entry to ``[-clip_value, clip_value]``, then the global norm to ``clip_norm``,
    then Adam (betas 0.9, 0.999; eps 1e-8). A value <= 0 disables that clip."""
    parts = []
    if clip_value > 0:
        parts.append(optax.clip(clip_value))
    if clip_norm > 0:
        parts.append(optax.clip_by_global_norm(clip_norm))
    parts.append(optax.adam(noam_schedule(peak_lr, warmup, floor_lr), b1=0.9, b2=0.999, eps=1e-8))
    return optax.chain(*parts)
