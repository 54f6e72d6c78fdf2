"""One interface over every trainable model, so the training loop, evaluation, sampling and the CLI treat them
alike and never switch on a model's name.

A :class:`ModelSpec` gives:

* ``config_class`` and ``presets`` (``demo``, ``cpu``, ``small``, ``paper``, ``tiny``);
* ``context_frames(cfg)``: frames a window needs before the predicted ones (``tau + lambda`` for the
  autoregressive models, 0 for the fixed-length one); ``frame_multiple(cfg)``: predicted frames per window must
  be a multiple of it;
* ``init(cfg, key, batch)``; ``loss(cfg, params, batch, noise)`` (training mode: mean nats per dimension, or the
  training objective of a non-probabilistic baseline); ``eval_nll(cfg, params, batch)`` (nats per dimension,
  dropout off; ``None`` where a model has no likelihood);
* ``noise(cfg, key, batch_size, frames)``: the training randomness (data-dropout masks) for a whole batch up
  front, a pytree with a leading batch axis that ``loss`` takes instead of a key, so a data-parallel step
  (each device one slice of the batch) equals a single-device step;
* ``rollout(cfg, params, key, controls, initial_poses, temperature, num_frames, global_cond)`` for the
  autoregressive models (``(batch, num_frames, D)`` after ``tau`` given poses), or ``None``;
  ``sample_long(cfg, params, key, controls, temperature)`` for the fixed-length model (``(batch, F, D)`` from
  controls alone), or ``None``;
* ``upgrade_params(params)``: parameters saved in an older layout, in the current one (run directories apply it
  when they load a checkpoint).

:func:`compiled_rollout` is the jitted ``rollout`` that sampling and evaluation share: one compilation per model
configuration and number of frames, whatever the temperature, controls or starting poses.

``batch`` is a dict with ``poses (B, N, D)``, ``controls (B, N, C)`` and optionally ``global_cond (B, G)`` and
``frame_mask (B, N)`` (1 on the frames that count, 0 on padding after a clip's end or on a clip's ends; only for a
spec with ``counted_frames``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import jax

from . import baselines, fixed_glow, moglow, windows


@dataclass(frozen=True)
class ModelSpec:
    name: str
    config_class: type
    presets: dict
    context_frames: Callable[[Any], int]
    init: Callable
    loss: Callable
    eval_nll: Callable | None
    noise: Callable = lambda cfg, key, batch, frames: {}
    frame_multiple: Callable[[Any], int] = lambda cfg: 1
    rollout: Callable | None = None
    sample_long: Callable | None = None
    #: False for a model whose samples do not depend on the temperature (the deterministic LSTM).
    stochastic: bool = True
    #: Parameters in an older layout (saved by an earlier version) to the current one; current ones unchanged.
    upgrade_params: Callable = lambda params: params
    #: ``counted_frames(cfg, frame_mask)``: the predicted frames ``(B, T)`` whose terms ``loss`` averages when a batch
    #: has a ``frame_mask``; None for a model whose loss cannot leave frames out.
    counted_frames: Callable | None = None

    @property
    def autoregressive(self) -> bool:
        return self.rollout is not None

    @property
    def masks_frames(self) -> bool:
        """Whether ``loss`` leaves out the frames a batch's ``frame_mask`` marks (padding, a clip's ends)."""
        return self.counted_frames is not None


def _dropout_noise(cfg, key, batch, frames):
    return {"keep": windows.dropout_mask(cfg, key, batch, frames)} if windows.uses_dropout(cfg) else {}


def _moglow_noise(cfg, key, batch, frames):
    """Data dropout, and (``cfg.control_noise``) the noise added to the controls, from one step's key: the dropout
    mask from the key itself (as before the control noise existed), the noise from a key folded from it."""
    out = _dropout_noise(cfg, key, batch, frames)
    if cfg.control_noise > 0:
        shape = (batch, frames, cfg.control_dim)
        out["controls"] = cfg.control_noise * jax.random.normal(jax.random.fold_in(key, 1), shape)
    return out


def _noisy_controls(batch, noise):
    return batch["controls"] + noise["controls"].astype(batch["controls"].dtype) if "controls" in noise else batch["controls"]


def _autoregressive_context(cfg) -> int:
    return cfg.tau + cfg.lookahead


_MOGLOW = ModelSpec(
    name="moglow",
    config_class=moglow.MoGlowConfig,
    presets=moglow.PRESETS,
    context_frames=_autoregressive_context,
    init=lambda cfg, key, b: moglow.init(cfg, key, b["poses"], b["controls"], b.get("global_cond")),
    loss=lambda cfg, p, b, noise: moglow.nll(cfg, p, b["poses"], _noisy_controls(b, noise), b.get("global_cond"),
                                             pose_keep=noise.get("keep"), frame_mask=b.get("frame_mask")),
    eval_nll=lambda cfg, p, b: moglow.nll(cfg, p, b["poses"], b["controls"], b.get("global_cond")),
    noise=_moglow_noise,
    rollout=moglow.sample,
    upgrade_params=moglow.upgrade_params,
    counted_frames=windows.counted_frames,
)

_FIXED = ModelSpec(
    name="fixed",
    config_class=fixed_glow.FixedGlowConfig,
    presets=fixed_glow.PRESETS,
    context_frames=lambda cfg: 0,
    init=lambda cfg, key, b: fixed_glow.init(cfg, key, b["poses"], b["controls"]),
    loss=lambda cfg, p, b, noise: fixed_glow.nll(cfg, p, b["poses"], b["controls"]),
    eval_nll=lambda cfg, p, b: fixed_glow.nll(cfg, p, b["poses"], b["controls"]),
    frame_multiple=lambda cfg: cfg.frame_multiple,
    sample_long=fixed_glow.sample_long,
    upgrade_params=fixed_glow.upgrade_params,
)


def _baseline(output: str) -> ModelSpec:
    def loss(cfg, p, b, noise):
        return baselines.loss(cfg, p, b["poses"], b["controls"], b.get("global_cond"), noise.get("keep"))

    def eval_nll(cfg, p, b):
        return baselines.loss(cfg, p, b["poses"], b["controls"], b.get("global_cond"))

    return ModelSpec(
        name=f"lstm_{output}",
        config_class=baselines.BaselineConfig,
        presets={k: replace(v, output=output) for k, v in baselines.PRESETS.items()},
        context_frames=_autoregressive_context,
        init=lambda cfg, key, b: baselines.init(cfg, key),
        loss=loss,
        eval_nll=None if output == "mse" else eval_nll,
        noise=_dropout_noise,
        rollout=baselines.sample,
        stochastic=output != "mse",
    )


SPECS: dict[str, ModelSpec] = {"moglow": _MOGLOW, "fixed": _FIXED, "lstm_mse": _baseline("mse"),
                               "lstm_gauss": _baseline("gauss")}


def register(spec_: ModelSpec) -> None:
    """Add a model (your own) under ``spec_.name``; the trainer, evaluation and CLI then accept it."""
    SPECS[spec_.name] = spec_


def spec(model_type: str) -> ModelSpec:
    if model_type not in SPECS:
        raise ValueError(f"unknown model_type {model_type!r}; choose from {sorted(SPECS)}")
    return SPECS[model_type]


@functools.lru_cache(maxsize=16)
def _jitted_rollout(rollout: Callable, cfg):
    return jax.jit(lambda p, k, c, x0, t, n, g: rollout(cfg, p, k, c, x0, t, n, g), static_argnums=5)


def compiled_rollout(model_type: str, cfg) -> Callable:
    """``rollout(params, key, controls, initial_poses, temperature, num_frames, global_cond=None)``: the model's
    ``rollout``, jitted once per configuration (the last 16 kept) and number of frames; the temperature is an
    argument, checked here (a finite number >= 0), so a new temperature does not compile again."""
    jitted = _jitted_rollout(spec(model_type).rollout, cfg)

    def rollout(params, key, controls, initial_poses, temperature, num_frames: int, global_cond=None):
        value = float(temperature)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"temperature must be a finite number >= 0, got {temperature}")
        # A Python float is traced weakly typed: the poses' dtype, and no new compilation per value.
        return jitted(params, key, controls, initial_poses, value, int(num_frames), global_cond)

    return rollout


def config_class(model_type: str) -> type:
    return spec(model_type).config_class


def preset(model_type: str, name: str):
    s = spec(model_type)
    if name not in s.presets:
        raise ValueError(f"model {model_type!r} has no preset {name!r}; choose from {sorted(s.presets)}")
    return s.presets[name]
