"""One interface over every trainable model, so the training loop, evaluation and CLI treat them alike.

A :class:`ModelSpec` gives: the config class and presets; ``context_frames(cfg)``, the frames a window
needs besides the predicted ones; ``init(cfg, key, batch)``; ``loss(cfg, params, batch, key)`` (training
mode, mean nats per dimension, or the training objective of a non-probabilistic baseline) and
``eval_nll(cfg, params, batch)`` (nats per dimension, dropout off; ``None`` where a model has no likelihood).
``batch`` is a dict with ``poses (B, N, D)``, ``controls (B, N, C)`` and optionally ``global_cond (B, G)``.

``noise(cfg, key, batch_size, frames)`` draws the training randomness (data-dropout masks) for a whole
batch up front, as a pytree with a leading batch axis; ``loss`` then takes it instead of a key. Drawing it
globally makes a data-parallel step (each device one slice of the batch) equal to a single-device step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from . import moglow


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
    frame_multiple: Callable[[Any], int] = lambda cfg: 1  # predicted frames must be a multiple of this


def _moglow_spec() -> ModelSpec:
    return ModelSpec(
        name="moglow",
        config_class=moglow.MoGlowConfig,
        presets=moglow.PRESETS,
        context_frames=lambda cfg: cfg.tau + cfg.lookahead,
        init=lambda cfg, key, b: moglow.init(cfg, key, b["poses"], b["controls"], b.get("global_cond")),
        loss=lambda cfg, p, b, noise: moglow.nll(cfg, p, b["poses"], b["controls"], b.get("global_cond"), pose_keep=noise.get("keep")),
        eval_nll=lambda cfg, p, b: moglow.nll(cfg, p, b["poses"], b["controls"], b.get("global_cond")),
        noise=lambda cfg, key, batch, frames: (
            {"keep": moglow.dropout_mask(cfg, key, batch, frames)} if cfg.dropout > 0 and cfg.tau > 0 else {}
        ),
    )


_SPECS: dict[str, Callable[[], ModelSpec]] = {"moglow": _moglow_spec}


def register(name: str, factory: Callable[[], ModelSpec]) -> None:
    _SPECS[name] = factory


def spec(model_type: str) -> ModelSpec:
    _load_optional()
    if model_type not in _SPECS:
        raise ValueError(f"unknown model_type {model_type!r}; choose from {sorted(_SPECS)}")
    return _SPECS[model_type]()


def config_class(model_type: str) -> type:
    return spec(model_type).config_class


def preset(model_type: str, name: str):
    s = spec(model_type)
    if name not in s.presets:
        raise ValueError(f"model {model_type!r} has no preset {name!r}; choose from {sorted(s.presets)}")
    return s.presets[name]


def _load_optional() -> None:
    """Import the modules that register further models (kept lazy to avoid import cycles)."""
    import importlib

    for mod in ("moglow_jax.models.fixed_glow", "moglow_jax.models.baselines"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
