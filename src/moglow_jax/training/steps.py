"""The training step (data parallel over a device mesh) and validation scoring."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from ..models import registry
from ..runs.config import TrainConfig


@functools.lru_cache(maxsize=8)
def _compiled_training(functions: tuple, model_type: str, model, optimizer_settings: tuple, devices: tuple):
    from .optim import make_optimizer

    spec = registry.spec(model_type)
    optimizer = make_optimizer(*optimizer_settings)
    step, replicated, data_sharding = data_parallel_step(TrainConfig(model_type=model_type, model=model), optimizer,
                                                         list(devices))
    init = jax.jit(lambda k, b: spec.init(model, k, b))
    return optimizer, step, init, replicated, data_sharding


def compiled_training(cfg: TrainConfig, devices) -> tuple:
    """``(optimizer, step, init, replicated, data_sharding)`` for a run configuration: the optimizer of its
    settings, the jitted data-parallel step (:func:`data_parallel_step`) and the jitted ``(key, batch) -> params``.
    Kept per model, optimizer settings and devices (the last 8), so that a process training several runs of one
    model (a resume, a notebook, the tests) traces and compiles them once; the step count and seed are not part of
    them."""
    settings = (cfg.peak_lr, cfg.warmup, cfg.floor_lr, cfg.clip_value, cfg.clip_norm)
    spec = registry.spec(cfg.model_type)  # its functions are part of the key: a model registered anew recompiles
    functions = (spec.init, spec.loss, spec.noise)
    return _compiled_training(functions, cfg.model_type, cfg.model, settings, tuple(devices))


def data_parallel_step(cfg: TrainConfig, optimizer, devices):
    """The jitted :func:`make_train_step` over a one-axis mesh of ``devices``: state replicated, every batch
    split along its first axis, the state argument donated. Returns ``(step, replicated, data_sharding)``."""
    mesh = jax.sharding.Mesh(np.array(devices), ("data",))
    replicated, data_sharding = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
    step = jax.jit(make_train_step(cfg, optimizer, mesh), donate_argnums=0, out_shardings=(replicated, replicated, replicated))
    return step, replicated, data_sharding


def make_train_step(cfg: TrainConfig, optimizer, mesh=None):
    """``(state, batch) -> (state, loss, finite)``. With a mesh, each device computes the loss and gradient
    of its slice of the batch (``shard_map``) and one ``pmean`` combines them: collectives stay outside the
    time and flow-step loops. A step whose loss, gradient or new parameters are not finite is not applied."""
    spec = registry.spec(cfg.model_type)

    def local_loss_and_grad(params, batch, noise):
        loss, grads = jax.value_and_grad(lambda p: spec.loss(cfg.model, p, batch, noise))(params)
        if mesh is not None and "frame_mask" in batch:
            # Each device's loss is the mean over its own counted frames: weigh the devices by those counts, so the
            # step equals one device's step over the whole batch.
            counted = jnp.sum(spec.counted_frames(cfg.model, batch["frame_mask"]))
            total = jax.lax.psum(counted, "data")
            loss, grads = jax.tree_util.tree_map(lambda a: jax.lax.psum(a * counted, "data") / total, (loss, grads))
        elif mesh is not None:
            loss, grads = jax.lax.pmean((loss, grads), "data")
        return loss, grads

    if mesh is not None:
        local_loss_and_grad = jax.shard_map(
            local_loss_and_grad, mesh=mesh, in_specs=(P(), P("data"), P("data")), out_specs=(P(), P()), check_vma=False
        )

    def train_step(state, batch):
        key = jax.random.fold_in(state["key"], state["step"])
        b, n = batch["poses"].shape[:2]
        noise = spec.noise(cfg.model, key, b, n)
        loss, grads = local_loss_and_grad(state["params"], batch, noise)
        updates, opt_state = optimizer.update(grads, state["opt_state"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        all_finite = lambda tree: jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(tree)]))
        finite = jnp.isfinite(loss) & all_finite(grads) & all_finite(params)
        keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, old)
        new_state = {
            "params": keep(params, state["params"]),
            "opt_state": keep(opt_state, state["opt_state"]),
            "step": state["step"] + finite.astype(state["step"].dtype),
            "key": state["key"],
        }
        return new_state, loss, finite

    return train_step
