"""MoGlow: an autoregressive, LSTM-conditioned Glow over poses (Henter, Alexanderson & Beskow, 2020).

Model, for frames ``t`` of a sequence of poses ``x_t`` (dim ``D``) and controls ``c_t`` (dim ``C``)::

    p(x | c) = prod_t p(x_t | x_{t-tau:t-1}, c_{t-tau:t+lambda}, h_t)

Each frame has its own Glow flow of ``K`` steps (actnorm, LU linear, affine coupling) over
``x_t``, with a standard normal prior. The conditioning vector ``cond_t`` of frame ``t`` is built by
:mod:`.windows` (past poses, control window, optional global vector). The coupling network of step ``k`` reads
``concat(z_lo, cond_t)`` (``z_lo``: the ``D // 2`` pass-through channels) through its own recurrent
network (2-layer LSTM by default; :mod:`.recurrent`, :mod:`.temporal_conv`) whose state carries across time,
then a zero-initialised linear layer giving shift (even outputs) and raw scale (odd outputs).

Windows: ``poses`` and ``controls`` of ``N`` frames predict frames ``tau .. N - 1 - lambda``
(``T = N - tau - lambda`` frames); recurrent states start at zero at the first predicted frame.

Speed variants live beside the plain maths, switchable and pinned equal by tests: the wavefront training
schedule (:mod:`.moglow_wavefront`, ``schedule``), the LSTM's hand-written backward pass (``fused_backward``) and
the generation plan (:mod:`.moglow_generation`, ``plan`` of :func:`generate_from_latent`).

Units: whatever the data pipeline gives (normalised features); see :mod:`moglow_jax.data`.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..flows.actnorm import ActNorm
from ..flows.base import standard_normal_log_prob
from ..flows.coupling import affine_generate, affine_normalise
from ..flows.linear import LULinear
from . import moglow_generation, moglow_wavefront, recurrent, windows
from .moglow_config import PRESETS, MoGlowConfig, StreamState, preset
from .windows import conditioning, dropout_mask

__all__ = [
    "MoGlowConfig", "PRESETS", "StreamState", "generation_plan", "conditioning", "count_parameters", "dropout_mask", "encode",
    "frame_log_likelihood", "generate_from_latent", "init", "initial_state", "log_prob_step", "make_sampler",
    "nll", "preset", "sample", "sample_from_latents", "step",
]

Array = jax.Array


# ----------------------------------------------------------------------------------------- building


def first_projection(cfg: MoGlowConfig, net, z_a: Array, cond: Array, cond_is_data: bool = False) -> Array:
    """Layer-0 input projection ``concat(z_a, cond) @ w_ih + b_ih`` without building the concatenation.

    With ``fused_backward`` (LSTM) the products take :func:`recurrent.project`'s reverse-mode rule, and with
    ``cond_is_data`` (training stops ``cond``'s gradient: controls and past poses are data)
    :func:`recurrent.project_data` forms only its weight gradient, never ``g @ w_c^T``. Otherwise plain products."""
    w = net[0]["w_ih"]
    if cfg.network != "lstm" or not cfg.fused_backward:
        return z_a @ w[: cfg.split] + cond @ w[cfg.split :] + net[0]["b_ih"]
    cond_projection = recurrent.project_data if cond_is_data else recurrent.project
    return recurrent.project(z_a, w[: cfg.split]) + cond_projection(cond, w[cfg.split :]) + net[0]["b_ih"]


def init(cfg: MoGlowConfig, key: Array, poses: Array, controls: Array, global_cond=None, dtype=jnp.float32):
    """Parameters, with every actnorm initialised from the predicted frames of this batch of windows.

    Fresh couplings output zero (identity shift, constant scale), so the data flows through the steps
    in the normalising order at init.
    """
    poses, controls, global_cond = windows.check_window(cfg, poses, controls, global_cond)
    x = poses[:, cfg.tau : poses.shape[1] - cfg.lookahead].astype(dtype)
    actnorm, linear = ActNorm(cfg.pose_dim), LULinear(cfg.pose_dim)
    in_dim = cfg.split + cfg.cond_dim

    def body(x, k):
        k_lin, k_net = jax.random.split(k)
        an = actnorm.init(None, x)
        x, _ = actnorm.inverse(an, x)
        lu = linear.init(k_lin, x)
        x, _ = linear.inverse(lu, x)
        net = recurrent.init_network(k_net, cfg.network, in_dim, cfg.hidden, cfg.num_layers, cfg.two_biases, dtype)
        out = {"w": jnp.zeros((cfg.hidden, cfg.out_dim), dtype), "b": jnp.zeros((cfg.out_dim,), dtype)}
        # The zero output layer makes the coupling a fixed per-channel scale: apply it so later actnorms see it.
        h = jnp.zeros(x.shape[:-1] + (cfg.out_dim,), dtype)
        x_b, _ = affine_normalise(x[..., cfg.split :], h, cfg.scale_kind)
        x = jnp.concatenate([x[..., : cfg.split], x_b], axis=-1)
        return x, {"actnorm": an, "linear": lu, "net": net, "out": out}

    _, params = lax.scan(body, x, jax.random.split(key, cfg.flow_steps))
    return params


def count_parameters(params) -> int:
    """Free parameters: every entry, except the LU layer's frozen permutation and signs and the fixed
    triangles (``lower`` and ``upper`` count only their strict triangles)."""
    total = 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        names = [getattr(p, "key", None) for p in path]
        if names[-1] in ("permutation", "sign"):
            continue
        if names[-1] in ("lower", "upper"):
            d = leaf.shape[-1]
            total += int(np.prod(leaf.shape[:-2])) * d * (d - 1) // 2
        else:
            total += int(np.prod(leaf.shape))
    return total


# ---------------------------------------------------------------------------------------- likelihood


def normalise_window(cfg: MoGlowConfig, params, x: Array, cond: Array, cond_is_data: bool = False):
    """``(z, log_det)``, each ``(batch, T, .)``, of the predicted frames ``x`` given ``cond``, by ``cfg.schedule``.
    ``cond_is_data``: the caller has stopped ``cond``'s gradient (see :func:`first_projection`)."""
    if cfg.schedule == "wavefront" and cfg.network in ("lstm", "gru"):
        return moglow_wavefront.normalise_window(cfg, params, x, cond)
    return normalise_window_sequential(cfg, params, x, cond, cond_is_data)


def normalise_window_sequential(cfg: MoGlowConfig, params, x: Array, cond: Array, cond_is_data: bool = False):
    """All frames of a window through the K steps (scan over steps; each recurrence scans over time).

    The K steps work time-major, ``(T, batch, .)`` (every op but the recurrences is per frame), so the
    recurrences need no transposes; only the inputs and outputs are transposed, once."""
    actnorm, linear = ActNorm(cfg.pose_dim), LULinear(cfg.pose_dim)
    x, cond = jnp.swapaxes(x, 0, 1), jnp.swapaxes(cond, 0, 1)

    def body(carry, p):
        x, log_det = carry
        x, ld1 = actnorm.inverse(p["actnorm"], x)
        x, ld2 = linear.inverse(p["linear"], x)
        z_a, x_b = x[..., : cfg.split], x[..., cfg.split :]
        h = recurrent.run_sequence(cfg.network, p["net"], first_projection(cfg, p["net"], z_a, cond, cond_is_data),
                                   fused_backward=cfg.fused_backward, time_major=True)
        z_b, ld3 = affine_normalise(x_b, h @ p["out"]["w"] + p["out"]["b"], cfg.scale_kind)
        return (jnp.concatenate([z_a, z_b], axis=-1), log_det + ld1 + ld2 + ld3), None

    (z, log_det), _ = lax.scan(body, (x, jnp.zeros(x.shape[:-1], x.dtype)), params)
    return jnp.swapaxes(z, 0, 1), jnp.swapaxes(log_det, 0, 1)


def frame_log_likelihood(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, dropout_key=None, pose_keep=None):
    """``log p(x_t | ...)`` in nats for every predicted frame, ``(batch, T)``.

    Training mode: ``dropout_key`` (each past-pose slot of each frame zeroed with probability
    ``cfg.dropout``) or an explicit ``pose_keep`` mask from :func:`dropout_mask`. Neither (default):
    evaluation, no dropout.
    """
    poses, controls, global_cond = windows.check_window(cfg, poses, controls, global_cond)
    keep = pose_keep
    if keep is None and dropout_key is not None and cfg.dropout > 0 and cfg.tau > 0:
        keep = dropout_mask(cfg, dropout_key, poses.shape[0], poses.shape[1])
    x, cond = windows.training_conditioning(cfg, poses, controls, global_cond, keep)
    z, log_det = normalise_window(cfg, params, x, cond, cond_is_data=True)
    return standard_normal_log_prob(z) + log_det


def nll(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, dropout_key=None, pose_keep=None) -> Array:
    """Mean negative log-likelihood in nats per dimension (the training loss)."""
    ll = frame_log_likelihood(cfg, params, poses, controls, global_cond, dropout_key=dropout_key, pose_keep=pose_keep)
    return -jnp.mean(ll) / cfg.pose_dim


def nats_per_dim_to_bits_per_frame(nats_per_dim, pose_dim: int):
    return nats_per_dim * pose_dim / math.log(2.0)


def encode(cfg: MoGlowConfig, params, poses, controls, global_cond=None) -> Array:
    """The latent ``z`` of every predicted frame, ``(batch, T, D)`` (teacher-forced, no dropout)."""
    poses, controls, global_cond = windows.check_window(cfg, poses, controls, global_cond)
    t = poses.shape[1] - cfg.tau - cfg.lookahead
    cond = conditioning(cfg, poses, controls, global_cond)
    return normalise_window(cfg, params, poses[:, cfg.tau : cfg.tau + t], cond)[0]


# ------------------------------------------------------------------------------------------ streaming


def initial_state(cfg: MoGlowConfig, initial_poses, initial_controls, global_cond=None) -> StreamState:
    """Rollout state from the first ``tau`` poses ``(batch, tau, D)`` and the first ``tau + lambda``
    controls ``(batch, tau + lambda, C)``; recurrent states start at zero."""
    history = windows.initial_history(cfg, initial_poses, initial_controls, global_cond)
    return _stream_state(cfg, history)


def _stream_state(cfg: MoGlowConfig, history: windows.History) -> StreamState:
    b = history.poses.shape[0]
    h, c = recurrent.zero_state(cfg.network, cfg.num_layers, b, cfg.hidden, history.poses.dtype)
    stack = lambda a: jnp.broadcast_to(a, (cfg.flow_steps,) + a.shape)
    return StreamState(stack(h), stack(c), *history)


@functools.cache
def _fresh_state_shape(network: str, layers: int, hidden: int) -> tuple[int, ...]:
    """The recurrent state's shape for batch 1, traced once per configuration (the check runs on every frame)."""
    return jax.eval_shape(lambda: recurrent.zero_state(network, layers, 1, hidden))[0].shape


def _check_state(cfg: MoGlowConfig, state) -> None:
    """A rollout state made for this configuration (from :func:`initial_state` or a previous step)."""
    if not isinstance(state, StreamState):
        raise ValueError(f"MoGlow: state must be a StreamState (moglow.initial_state), got {type(state).__name__}")
    want = _fresh_state_shape(cfg.network, cfg.num_layers, cfg.hidden)
    b = state.poses.shape[0] if state.poses.ndim == 3 else None
    if (state.poses.ndim != 3 or state.poses.shape[1:] != (cfg.tau, cfg.pose_dim)
            or state.h.shape != (cfg.flow_steps, want[0], b, want[2])):
        raise ValueError(f"MoGlow: the state does not belong to this model: poses {tuple(state.poses.shape)}, "
                         f"conditioner state {tuple(state.h.shape)}; expected (batch, {cfg.tau}, {cfg.pose_dim}) and "
                         f"({cfg.flow_steps}, {want[0]}, batch, {want[2]})")


def _advance(state: StreamState, h, c, pose, controls) -> StreamState:
    return StreamState(h, c, *windows.advance(state.history, pose, controls))


def _generate_plain(cfg: MoGlowConfig, params, cond, z, h, c):
    """The flow steps K-1 .. 0 in the generative direction, each through its own layers' ``forward``."""
    actnorm, linear = ActNorm(cfg.pose_dim), LULinear(cfg.pose_dim)

    def body(z, xs):
        p, h, c = xs
        z_a, z_b = z[:, : cfg.split], z[:, cfg.split :]
        top, (h, c) = recurrent.run_step(cfg.network, p["net"], first_projection(cfg, p["net"], z_a, cond), (h, c))
        x_b, _ = affine_generate(z_b, top @ p["out"]["w"] + p["out"]["b"], cfg.scale_kind)
        x, _ = linear.forward(p["linear"], jnp.concatenate([z_a, x_b], axis=-1))
        x, _ = actnorm.forward(p["actnorm"], x)
        return x, (h, c)

    pose, (h, c) = lax.scan(body, z, (params, h, c), reverse=True)
    return pose, h, c


generation_plan = moglow_generation.generation_plan


def generate_from_latent(cfg: MoGlowConfig, params, state: StreamState, control, z, plan=None) -> tuple[Array, StreamState]:
    """One frame in the generative direction from a given latent ``z`` ``(batch, D)``.

    ``plan``: a :class:`moglow_generation.GenerationPlan` precomputed by a rollout (:func:`generation_plan`),
    None to build one in this call, or False for the plain path (each flow step's layers in turn; same values).
    """
    _check_state(cfg, state)
    control = windows.check_control(cfg, state.history, control)
    z = windows.float_array("MoGlow", "z", z, f"(batch, {cfg.pose_dim})")
    if z.shape != state.poses.shape[:1] + (cfg.pose_dim,):
        raise ValueError(f"MoGlow: z must have shape ({state.poses.shape[0]}, {cfg.pose_dim}), got {z.shape}")
    cond, controls = windows.frame_cond(state.history, control)
    z = z.astype(state.poses.dtype)
    if plan is False:
        pose, h, c = _generate_plain(cfg, params, cond, z, state.h, state.c)
    else:
        plan = generation_plan(cfg, params) if plan is None else plan
        pose, h, c = moglow_generation.generate(cfg, params, cond, z, state.h, state.c, plan)
    return pose, _advance(state, h, c, pose, controls)


def _check_temperature(temperature) -> None:
    try:
        value = float(temperature)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return  # traced: the caller vouches for it (sample() checks before tracing)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"MoGlow: temperature must be a finite number >= 0, got {temperature}")


def step(cfg: MoGlowConfig, params, state: StreamState, control, key, temperature=1.0, plan=None) -> tuple[Array, StreamState]:
    """Streaming generation of one frame: ``control`` is ``c_{t+lambda}`` ``(batch, C)``.

    Draws ``z = temperature * N(0, I)`` from ``key`` (exactly 0 at temperature 0) and returns the
    pose ``(batch, D)`` and the next state. The same keys give the same poses as :func:`sample`.
    A streaming loop passes ``plan = generation_plan(cfg, params)``, computed once, to every call.
    """
    _check_temperature(temperature)
    eps = jax.random.normal(key, (state.poses.shape[0], cfg.pose_dim), state.poses.dtype)
    return generate_from_latent(cfg, params, state, control, eps * temperature, plan)


def log_prob_step(cfg: MoGlowConfig, params, state: StreamState, pose, control) -> tuple[Array, Array, StreamState]:
    """Streaming normalising direction: ``(log p(x_t | past), z_t, next state)`` for one frame."""
    _check_state(cfg, state)
    control = windows.check_control(cfg, state.history, control)
    pose = windows.float_array("MoGlow", "pose", pose, f"(batch, {cfg.pose_dim})")
    if pose.shape != state.poses.shape[:1] + (cfg.pose_dim,):
        raise ValueError(f"MoGlow: pose must have shape ({state.poses.shape[0]}, {cfg.pose_dim}), got {pose.shape}")
    cond, controls = windows.frame_cond(state.history, control)
    actnorm, linear = ActNorm(cfg.pose_dim), LULinear(cfg.pose_dim)

    def body(carry, xs):
        x, log_det = carry
        p, h, c = xs
        x, ld1 = actnorm.inverse(p["actnorm"], x)
        x, ld2 = linear.inverse(p["linear"], x)
        z_a, x_b = x[:, : cfg.split], x[:, cfg.split :]
        top, (h, c) = recurrent.run_step(cfg.network, p["net"], first_projection(cfg, p["net"], z_a, cond), (h, c))
        z_b, ld3 = affine_normalise(x_b, top @ p["out"]["w"] + p["out"]["b"], cfg.scale_kind)
        return (jnp.concatenate([z_a, z_b], axis=-1), log_det + ld1 + ld2 + ld3), (h, c)

    zero = jnp.zeros(pose.shape[:1], pose.dtype)
    (z, log_det), (h, c) = lax.scan(body, (pose, zero), (params, state.h, state.c))
    return standard_normal_log_prob(z) + log_det, z, _advance(state, h, c, pose, controls)


# ------------------------------------------------------------------------------------------- sampling


def sample_from_latents(cfg: MoGlowConfig, params, latents, controls, initial_poses, global_cond=None) -> Array:
    """Decode given per-frame latents ``(batch, frames, D)`` autoregressively: ``(batch, frames, D)``."""
    latents = windows.float_array("MoGlow", "latents", latents, f"(batch, frames, {cfg.pose_dim})")
    if latents.ndim != 3 or latents.shape[-1] != cfg.pose_dim:
        raise ValueError(f"MoGlow: latents must have shape (batch, frames, {cfg.pose_dim}), got {latents.shape}")
    history, future = windows.rollout_inputs(cfg, controls, initial_poses, latents.shape[1], global_cond)
    if latents.shape[0] != history.poses.shape[0]:
        raise ValueError(f"MoGlow: latents batch {latents.shape[0]} != initial_poses batch {history.poses.shape[0]}")
    state = _stream_state(cfg, history)
    plan = generation_plan(cfg, params)

    def body(state, xs):
        control, z = xs
        pose, state = generate_from_latent(cfg, params, state, control, z, plan)
        return state, pose

    _, poses = lax.scan(body, state, (future, jnp.swapaxes(latents, 0, 1)))
    return jnp.swapaxes(poses, 0, 1)


def sample(cfg: MoGlowConfig, params, key, controls, initial_poses, temperature=1.0, num_frames: int | None = None,
           global_cond=None) -> Array:
    """Autoregressive rollout of ``num_frames`` frames for a batch of independent characters.

    ``controls``: ``(batch, tau + num_frames + lambda, C)``, the first ``tau`` belonging to the
    ``initial_poses`` ``(batch, tau, D)``. Frame ``i`` draws its latent from ``jax.random.split(key,
    num_frames)[i]``. One ``lax.scan`` over time (flow steps scanned inside); jit it with ``cfg`` and
    ``num_frames`` static (:func:`make_sampler` does). Returns ``(batch, num_frames, D)``.
    """
    _check_temperature(temperature)
    if num_frames is None:
        num_frames = jnp.shape(controls)[1] - cfg.tau - cfg.lookahead
    if num_frames < 1:
        raise ValueError(f"MoGlow: num_frames must be >= 1, got {num_frames}")
    history, future = windows.rollout_inputs(cfg, controls, initial_poses, num_frames, global_cond)
    state = _stream_state(cfg, history)
    keys = jax.random.split(key, num_frames)
    plan = generation_plan(cfg, params)

    def body(state, xs):
        control, k = xs
        pose, state = step(cfg, params, state, control, k, temperature, plan)
        return state, pose

    _, poses = lax.scan(body, state, (future, keys))
    return jnp.swapaxes(poses, 0, 1)


def make_sampler(cfg: MoGlowConfig, num_frames: int):
    """A jit-compiled ``sampler(params, key, controls, initial_poses, temperature, global_cond=None)``; the same
    keys give the same poses as :func:`sample` (the temperature is passed in the poses' dtype).

    The temperature is checked in Python before the (traced) call, so a negative value is an error.
    """
    compiled = jax.jit(lambda p, k, c, x0, t, g: sample(cfg, p, k, c, x0, t, num_frames, g))

    def sampler(params, key, controls, initial_poses, temperature=1.0, global_cond=None):
        _check_temperature(temperature)
        initial_poses = jnp.asarray(initial_poses)
        return compiled(params, key, controls, initial_poses, jnp.asarray(temperature, initial_poses.dtype), global_cond)

    return sampler
