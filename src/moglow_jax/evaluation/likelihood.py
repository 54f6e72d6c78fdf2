"""Held-out likelihood: the mean NLL of a set of windows under a trained model (validation and evaluation)."""

from __future__ import annotations

import functools

import jax
import numpy as np

from ..data import dataset as D
from ..models import registry


def make_eval(cfg):
    """A jitted ``(params, batch) -> NLL`` for the run configuration ``cfg``, or None for a model without a likelihood
    (one per model, the last 8 kept: scoring several runs of one model compiles once)."""
    return _jitted_eval(registry.spec(cfg.model_type).eval_nll, cfg.model)


@functools.lru_cache(maxsize=8)
def _jitted_eval(eval_nll, model):
    if eval_nll is None:
        return None
    return jax.jit(lambda params, batch: eval_nll(model, params, batch))


def evaluate_windows(cfg, params, windows: dict, batch_size: int = 64, eval_fn=None) -> float:
    """Mean NLL (nats per dimension, dropout off) over every window: chunks of ``batch_size`` (one compile) and
    a shorter last chunk scored on its own, weighted by its size."""
    eval_fn = eval_fn or make_eval(cfg)
    n = len(windows["poses"])
    if n == 0:
        raise ValueError("evaluate_windows: no windows to score")
    bs = min(batch_size, n)
    total = 0.0
    for s in range(0, n, bs):
        chunk = {k: v[s : s + bs] for k, v in windows.items() if k in ("poses", "controls")}
        if cfg.condition_on_style and "style" in windows:
            chunk["global_cond"] = np.eye(len(D.STYLES), dtype=np.float32)[windows["style"][s : s + bs]]
        total += float(eval_fn(params, chunk)) * len(chunk["poses"])
    return total / n
