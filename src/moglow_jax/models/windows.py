"""Windows and conditioning shared by the autoregressive models (MoGlow and the LSTM baselines).

A model configuration here is any object with ``pose_dim`` ``D``, ``control_dim`` ``C``, ``tau`` (past poses
seen), ``lookahead`` ``lambda`` (future controls seen) and ``global_dim`` ``G`` (a per-sequence vector such as
a style; 0 for none).

Window: ``poses (batch, N, D)`` and ``controls (batch, N, C)`` predict frames ``tau .. N - 1 - lambda``, so
``T = N - tau - lambda`` frames. The conditioning vector of predicted frame ``t`` is

    cond_t = concat(x_{t-tau}, ..., x_{t-1}, c_{t-tau}, ..., c_{t+lambda}, g)      (oldest first)

of size :func:`cond_dim`. A rollout keeps a :class:`History` (the last ``tau`` poses and ``tau + lambda``
controls) and appends each generated pose to it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array


class History(NamedTuple):
    """What a rollout remembers: ``poses (batch, tau, D)``, ``controls (batch, tau + lambda, C)`` and
    ``global_cond (batch, G)``."""

    poses: Array
    controls: Array
    global_cond: Array


def cond_dim(cfg) -> int:
    """Size of ``cond_t``: ``tau * D + (tau + lambda + 1) * C + G``."""
    return cfg.tau * cfg.pose_dim + (cfg.tau + cfg.lookahead + 1) * cfg.control_dim + cfg.global_dim


def predicted_frames(cfg, window_frames: int) -> int:
    return window_frames - cfg.tau - cfg.lookahead


def float_array(model: str, name: str, value, shape_desc: str) -> Array:
    value = jnp.asarray(value)
    if not jnp.issubdtype(value.dtype, jnp.floating):
        raise ValueError(f"{model}: {name} must be floating point with shape {shape_desc}, got dtype {value.dtype}")
    return value


def check_window(cfg, poses, controls, global_cond, model: str = "MoGlow"):
    """Validate a training or scoring window; returns ``(poses, controls, global_cond)`` as arrays."""
    poses = float_array(model, "poses", poses, f"(batch, frames, {cfg.pose_dim})")
    controls = float_array(model, "controls", controls, f"(batch, frames, {cfg.control_dim})")
    if poses.ndim != 3 or poses.shape[-1] != cfg.pose_dim:
        raise ValueError(f"{model}: poses must have shape (batch, frames, {cfg.pose_dim}), got {poses.shape}")
    if controls.ndim != 3 or controls.shape[-1] != cfg.control_dim:
        raise ValueError(f"{model}: controls must have shape (batch, frames, {cfg.control_dim}), got {controls.shape}")
    if controls.shape[:2] != poses.shape[:2]:
        raise ValueError(f"{model}: controls {controls.shape} must cover the same (batch, frames) as poses {poses.shape}")
    if poses.shape[1] < cfg.tau + cfg.lookahead + 1:
        raise ValueError(
            f"{model}: a window needs at least tau + lookahead + 1 = {cfg.tau + cfg.lookahead + 1} frames, "
            f"got {poses.shape[1]}"
        )
    return poses, controls, check_global(cfg, global_cond, poses.shape[0], model)


def check_global(cfg, global_cond, batch: int, model: str = "MoGlow") -> Array:
    if cfg.global_dim == 0:
        if global_cond is not None:
            raise ValueError(f"{model}: global_cond given but the model has global_dim=0")
        return jnp.zeros((batch, 0), jnp.float32)
    if global_cond is None:
        raise ValueError(f"{model}: this model needs global_cond of shape ({batch}, {cfg.global_dim})")
    global_cond = float_array(model, "global_cond", global_cond, f"(batch, {cfg.global_dim})")
    if global_cond.shape != (batch, cfg.global_dim):
        raise ValueError(f"{model}: global_cond must have shape ({batch}, {cfg.global_dim}), got {global_cond.shape}")
    return global_cond


def conditioning(cfg, poses: Array, controls: Array, global_cond: Array, pose_keep=None) -> Array:
    """``cond_t`` for every predicted frame: ``(batch, T, cond_dim)``.

    ``pose_keep`` ``(batch, T, tau)``: 1 keeps a past-pose slot, 0 replaces it by zeros (data dropout).
    """
    b, n, _ = poses.shape
    t = n - cfg.tau - cfg.lookahead
    if cfg.tau == 0:
        past = jnp.zeros((b, t, 0, cfg.pose_dim), poses.dtype)
    else:
        past = jnp.stack([poses[:, j : j + t] for j in range(cfg.tau)], axis=2)  # (b, T, tau, D)
    if pose_keep is not None:
        past = past * pose_keep[..., None].astype(past.dtype)
    ctrl = jnp.concatenate([controls[:, j : j + t] for j in range(cfg.tau + cfg.lookahead + 1)], axis=-1)
    glob = jnp.broadcast_to(global_cond[:, None, :].astype(poses.dtype), (b, t, cfg.global_dim))
    return jnp.concatenate([past.reshape(b, t, cfg.tau * cfg.pose_dim), ctrl, glob], axis=-1)


def check_dropout(model: str, cfg) -> None:
    for name in ("dropout", "history_dropout"):
        if not 0.0 <= getattr(cfg, name) < 1.0:
            raise ValueError(f"{model}.{name} must be in [0, 1), got {getattr(cfg, name)}")


def uses_dropout(cfg) -> bool:
    """Whether training draws a data-dropout mask (some past pose can be dropped)."""
    return cfg.tau > 0 and (cfg.dropout > 0 or cfg.history_dropout > 0)


def dropout_mask(cfg, key, batch: int, frames: int) -> Array:
    """Data dropout: ``(batch, T, tau)`` booleans for windows of ``frames`` frames; False drops a past-pose slot.

    Each slot of each predicted frame is dropped with probability ``cfg.dropout``, and, independently, every slot
    of a whole window with probability ``cfg.history_dropout``: in such a window only the controls and
    ``global_cond`` (the style) say what the motion is, so the model must learn to read them.
    """
    t = frames - cfg.tau - cfg.lookahead
    if cfg.history_dropout == 0:  # the key as it was used before whole-window dropout existed: runs reproduce
        return jax.random.bernoulli(key, 1.0 - cfg.dropout, (batch, t, cfg.tau))
    slot_key, window_key = jax.random.split(key)
    slots = jax.random.bernoulli(slot_key, 1.0 - cfg.dropout, (batch, t, cfg.tau))
    windows_kept = jax.random.bernoulli(window_key, 1.0 - cfg.history_dropout, (batch, 1, 1))
    return slots & windows_kept


def training_conditioning(cfg, poses, controls, global_cond, pose_keep=None) -> tuple[Array, Array]:
    """``(x, cond)`` of a window: the predicted frames ``(batch, T, D)`` and their conditioning, which takes no
    gradient (past poses and controls are data)."""
    t = poses.shape[1] - cfg.tau - cfg.lookahead
    cond = lax.stop_gradient(conditioning(cfg, poses, controls, global_cond, pose_keep))
    return poses[:, cfg.tau : cfg.tau + t], cond


# ------------------------------------------------------------------------------------------ rollout


def initial_history(cfg, initial_poses, initial_controls, global_cond=None, model: str = "MoGlow") -> History:
    """The first ``tau`` poses ``(batch, tau, D)`` and ``tau + lambda`` controls ``(batch, tau + lambda, C)``."""
    initial_poses = float_array(model, "initial_poses", initial_poses, f"(batch, {cfg.tau}, {cfg.pose_dim})")
    initial_controls = float_array(model, "initial_controls", initial_controls,
                                   f"(batch, {cfg.tau + cfg.lookahead}, {cfg.control_dim})")
    if initial_poses.ndim != 3 or initial_poses.shape[1:] != (cfg.tau, cfg.pose_dim):
        raise ValueError(f"{model}: initial_poses must have shape (batch, {cfg.tau}, {cfg.pose_dim}), "
                         f"got {initial_poses.shape}")
    b = initial_poses.shape[0]
    want = (b, cfg.tau + cfg.lookahead, cfg.control_dim)
    if initial_controls.shape != want:
        raise ValueError(f"{model}: initial_controls must have shape {want} (tau + lookahead frames), "
                         f"got {initial_controls.shape}")
    return History(initial_poses, initial_controls, check_global(cfg, global_cond, b, model))


def check_control(cfg, history: History, control, model: str = "MoGlow") -> Array:
    control = float_array(model, "control", control, f"(batch, {cfg.control_dim})")
    if control.shape != (history.poses.shape[0], cfg.control_dim):
        raise ValueError(f"{model}: control must have shape ({history.poses.shape[0]}, {cfg.control_dim}), "
                         f"got {control.shape}")
    return control


def frame_cond(history: History, control: Array) -> tuple[Array, Array]:
    """``cond_t`` ``(batch, cond_dim)`` from the history and the newest control ``c_{t+lambda}``, and the
    control window to keep for the next frame."""
    window = jnp.concatenate([history.controls, control[:, None, :].astype(history.controls.dtype)], axis=1)
    b = window.shape[0]
    cond = jnp.concatenate(
        [history.poses.reshape(b, -1), window.reshape(b, -1), history.global_cond.astype(window.dtype)], axis=-1
    )
    return cond, window[:, 1:]


def advance(history: History, pose: Array, controls: Array) -> History:
    """The history after generating ``pose`` ``(batch, D)``; ``controls`` from :func:`frame_cond`."""
    poses = history.poses
    if poses.shape[1]:
        poses = jnp.concatenate([poses[:, 1:], pose[:, None, :].astype(poses.dtype)], axis=1)
    return History(poses, controls, history.global_cond)


def rollout_inputs(cfg, controls, initial_poses, num_frames: int, global_cond, model: str = "MoGlow"):
    """``(history, future)``: the rollout's start and the controls it reads, ``(frames, batch, C)``."""
    controls = float_array(model, "controls", controls, f"(batch, tau + num_frames + lookahead, {cfg.control_dim})")
    need = cfg.tau + num_frames + cfg.lookahead
    if controls.ndim != 3 or controls.shape[-1] != cfg.control_dim:
        raise ValueError(f"{model}: controls must have shape (batch, frames, {cfg.control_dim}), got {controls.shape}")
    if controls.shape[1] < need:
        raise ValueError(
            f"{model}: {num_frames} frames need tau + num_frames + lookahead = {need} controls per character "
            f"(the first tau go with initial_poses), got {controls.shape[1]}"
        )
    history = initial_history(cfg, initial_poses, controls[:, : cfg.tau + cfg.lookahead], global_cond, model)
    if controls.shape[0] != history.poses.shape[0]:
        raise ValueError(f"{model}: controls batch {controls.shape[0]} != initial_poses batch {history.poses.shape[0]}")
    return history, jnp.swapaxes(controls[:, cfg.tau + cfg.lookahead : need], 0, 1)


def counted_frames(cfg, frame_mask):
    """``(batch, T)``: 1 for a predicted frame whose own frame and the last frame its conditioning reads (``lookahead``
    after it) are both 1 in ``frame_mask`` ``(batch, N)``, else 0. MoGlow's training loss and the data-parallel
    step's device weights (``training.steps``) both count these."""
    mask = jnp.asarray(frame_mask)
    t = mask.shape[1] - cfg.tau - cfg.lookahead
    return mask[:, cfg.tau : cfg.tau + t] * mask[:, cfg.tau + cfg.lookahead : cfg.tau + cfg.lookahead + t]
