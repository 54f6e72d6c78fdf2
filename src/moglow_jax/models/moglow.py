"""MoGlow: an autoregressive, LSTM-conditioned Glow over poses (Henter, Alexanderson & Beskow, 2020).

Model, for frames ``t`` of a sequence of poses ``x_t`` (dim ``D``) and controls ``c_t`` (dim ``C``)::

    p(x | c) = prod_t p(x_t | x_{t-tau:t-1}, c_{t-tau:t+lambda}, h_t)

Each frame has its own Glow flow of ``K`` steps over ``x_t``, with a standard normal prior: :func:`flow` builds it
from :mod:`moglow_jax.flows`, ``Stack(Chain([ActNorm, LULinear, AffineCoupling]), K)``, a sequence bijector
(:mod:`moglow_jax.flows.sequence`). The conditioning vector ``cond_t`` of frame ``t`` is built by :mod:`.windows`
(past poses, control window, optional global vector) and is the flow's context. The coupling of step ``k`` reads
``concat(z_lo, cond_t)`` (``z_lo``: the ``D // 2`` pass-through channels) through its own sequence conditioner
(a 2-layer LSTM by default; :mod:`moglow_jax.flows.sequence_conditioners`) whose state carries across time,
then a zero-initialised linear layer giving shift (even outputs) and raw scale (odd outputs). This module
assembles windows, initialisation, the likelihood and the samplers around that flow; every function takes
``flow=`` to run another one (your own coupling or conditioner: ``flow(cfg, coupling=...)``). With
``cfg.carry`` set, a fixed conditional affine map follows the flow (:mod:`.foot_carry`: a foot joint that was
in contact is drawn toward where it stood in the world), and with ``cfg.bone_carry`` a fixed radial map
(:mod:`.bone_carry`: carried joints drawn toward their bones' lengths); both in :mod:`.carries`, their
log-determinants part of the likelihood.

Windows: ``poses`` and ``controls`` of ``N`` frames predict frames ``tau .. N - 1 - lambda``
(``T = N - tau - lambda`` frames); recurrent states start at zero at the first predicted frame.

The flow sees sequences time-major, ``(T, batch, D)`` (its recurrences loop over the leading axis, with no
transposes); a custom flow's sequence conditioners are built with ``time_major=True``.

Speed variants live beside the plain maths, switchable and pinned equal by tests: the LSTM's hand-written backward
pass (``fused_backward``) and the generation plan (:func:`generation_plan`, the flow's parameters laid out once
for its one-frame passes by :func:`moglow_jax.flows.sequence.prepare`; ``plan`` of :func:`generate_from_latent`);
``benchmarks/variants.py`` measures each against its plain path.

Units: whatever the data pipeline gives (normalised features); see :mod:`moglow_jax.data`.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..flows import sequence, sequence_conditioners
from ..flows.coupling import AffineCoupling, Coupling
from ..flows.glow import STEP_NAMES, glow
from . import windows
from .carries import carry_generate, carry_normalise
from .moglow_config import PRESETS, MoGlowConfig, StreamState, preset
from .windows import conditioning, dropout_mask

__all__ = [
    "MoGlowConfig", "PRESETS", "STEP_NAMES", "StreamState", "carry_generate", "carry_normalise", "conditioning",
    "count_parameters", "dropout_mask", "encode", "flow", "frame_log_likelihood", "generate_from_latent",
    "generation_plan", "init", "initial_state", "log_prob_step", "make_sampler", "nll", "preset", "sample",
    "sample_from_latents", "step", "upgrade_params",
]

Array = jax.Array

# ----------------------------------------------------------------------------------------- building


def flow(cfg: MoGlowConfig, coupling=None, context_is_data: bool = False):
    """The per-frame flow: ``K`` steps of ``Chain([ActNorm, LULinear, coupling])`` (:func:`moglow_jax.flows.glow`,
    members named :data:`STEP_NAMES`), scanned over the steps.

    ``coupling``: None for an affine coupling with ``cfg``'s conditioner (``network``, ``hidden``,
    ``num_layers``, ...), or any bijector of dim ``pose_dim`` taking the ``cond_dim`` context (for instance
    ``AffineCoupling(D, MLP(...), cfg.cond_dim, scale_kind="additive")``). ``context_is_data``: the context takes no
    gradient (training: controls and past poses are data; see :mod:`moglow_jax.flows.sequence_conditioners`).
    """
    if coupling is None:
        network = sequence_conditioners.network(
            cfg.network, cfg.hidden, cfg.num_layers, two_biases=cfg.two_biases, fused_backward=cfg.fused_backward,
            time_major=True, context_is_data=context_is_data)
        if cfg.transformer == "affine":
            coupling = AffineCoupling(cfg.pose_dim, network, cfg.cond_dim, cfg.scale_kind)
        else:
            coupling = Coupling(cfg.pose_dim, network, cfg.coupling_transformer, cfg.cond_dim)
    return glow(cfg.pose_dim, cfg.flow_steps, coupling=coupling)


def _members(bijector):
    """Every bijector inside ``bijector`` (itself included)."""
    yield bijector
    for child in (getattr(bijector, "bijectors", ()) or ()):
        yield from _members(child)
    for name in ("step", "bijector"):
        if hasattr(bijector, name):
            yield from _members(getattr(bijector, name))


def check_flow(cfg: MoGlowConfig, f) -> None:
    """A flow for this configuration: its dim is ``pose_dim``, and every sequence conditioner reads time-major."""
    if getattr(f, "dim", None) != cfg.pose_dim:
        raise ValueError(f"MoGlow: the flow must have dim pose_dim={cfg.pose_dim}, got {getattr(f, 'dim', None)}")
    for member in _members(f):
        conditioner = getattr(member, "conditioner", None)
        if sequence_conditioners.is_sequence_conditioner(conditioner) and not getattr(conditioner, "time_major", False):
            raise ValueError(f"MoGlow: the flow's sequences are time-major, (T, batch, D): build its sequence "
                             f"conditioner {type(conditioner).__name__} with time_major=True")


def _flow(cfg: MoGlowConfig, f, context_is_data: bool = False):
    if f is None:
        return flow(cfg, context_is_data=context_is_data)
    check_flow(cfg, f)
    return f


def _base(cfg: MoGlowConfig, base):
    return cfg.base_distribution if base is None else base


def _time_major(a: Array) -> Array:
    return jnp.swapaxes(a, 0, 1)


def init(cfg: MoGlowConfig, key: Array, poses: Array, controls: Array, global_cond=None, dtype=jnp.float32, *,
         flow=None):
    """Parameters, with every actnorm initialised from the predicted frames of this batch of windows.

    Fresh couplings output zero (identity shift, constant scale), so the data flows through the steps
    in the normalising order at init (:meth:`moglow_jax.flows.Chain.init`).
    """
    poses, controls, global_cond = windows.check_window(cfg, poses, controls, global_cond)
    x = poses[:, cfg.tau : poses.shape[1] - cfg.lookahead].astype(dtype)
    cond = conditioning(cfg, poses, controls, global_cond).astype(dtype)
    return _flow(cfg, flow).init(key, _time_major(carry_normalise(cfg, x, cond)[0]), _time_major(cond))


def upgrade_params(params):
    """Parameters saved before the flow was composed from :mod:`moglow_jax.flows` (one dict per step with
    ``actnorm``, ``linear``, ``net`` and ``out``), in the current layout (``actnorm``, ``linear`` and ``coupling``
    holding ``{"conditioner": {"net", "out"}}``); current parameters are returned unchanged. The same numbers:
    only the nesting differs."""
    if isinstance(params, dict) and set(params) == {"actnorm", "linear", "net", "out"}:
        return {"actnorm": params["actnorm"], "linear": params["linear"],
                "coupling": {"conditioner": {"net": params["net"], "out": params["out"]}}}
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


def normalise_window(cfg: MoGlowConfig, params, x: Array, cond: Array, cond_is_data: bool = False, flow=None):
    """``(z, log_det)``, each ``(batch, T, .)``, of the predicted frames ``x`` given ``cond``: the flow's
    whole-sequence normalising pass. ``cond_is_data``: the caller has stopped ``cond``'s gradient (training)."""
    f = _flow(cfg, flow, context_is_data=cond_is_data)
    x, carry_log_det = carry_normalise(cfg, x, cond)
    z, log_det = f.inverse(params, _time_major(x), _time_major(cond))
    return _time_major(z), _time_major(log_det) + carry_log_det


def frame_log_likelihood(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, dropout_key=None,
                         pose_keep=None, flow=None, base=None):
    """``log p(x_t | ...)`` in nats for every predicted frame, ``(batch, T)``, under the latent distribution
    ``base`` (:mod:`moglow_jax.flows.distributions`; None: ``cfg.base_distribution``).

    Training mode: ``dropout_key`` (each past-pose slot of each frame zeroed with probability
    ``cfg.dropout``, a whole window's with ``cfg.history_dropout``) or an explicit ``pose_keep`` mask from
    :func:`dropout_mask`. Neither (default):
    evaluation, no dropout.
    """
    poses, controls, global_cond = windows.check_window(cfg, poses, controls, global_cond)
    keep = pose_keep
    if keep is None and dropout_key is not None and windows.uses_dropout(cfg):
        keep = dropout_mask(cfg, dropout_key, poses.shape[0], poses.shape[1])
    x, cond = windows.training_conditioning(cfg, poses, controls, global_cond, keep)
    z, log_det = normalise_window(cfg, params, x, cond, cond_is_data=True, flow=flow)
    return _base(cfg, base).log_prob(z) + log_det


def nll(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, dropout_key=None, pose_keep=None,
        flow=None, base=None, frame_mask=None) -> Array:
    """Mean negative log-likelihood in nats per dimension (the training loss).

    ``frame_mask`` ``(batch, N)`` over the window's frames (:class:`moglow_jax.data.sampler.WindowSampler`): 1 on
    the frames that count, 0 on padding after a clip's end (and on a clip's ends, when they are left out); the mean
    is over the predicted frames :func:`~moglow_jax.models.windows.counted_frames` keeps. The conditioners are
    causal, so with padding alone this is the NLL of the window cut where its padding starts."""
    ll = frame_log_likelihood(cfg, params, poses, controls, global_cond, dropout_key=dropout_key, pose_keep=pose_keep,
                              flow=flow, base=base)
    if frame_mask is None:
        return -jnp.mean(ll) / cfg.pose_dim
    counted = windows.counted_frames(cfg, frame_mask).astype(ll.dtype)
    return -jnp.sum(ll * counted) / jnp.maximum(jnp.sum(counted), 1.0) / cfg.pose_dim


def nats_per_dim_to_bits_per_frame(nats_per_dim, pose_dim: int):
    return nats_per_dim * pose_dim / math.log(2.0)


def encode(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, flow=None) -> Array:
    """The latent ``z`` of every predicted frame, ``(batch, T, D)`` (teacher-forced, no dropout)."""
    poses, controls, global_cond = windows.check_window(cfg, poses, controls, global_cond)
    t = poses.shape[1] - cfg.tau - cfg.lookahead
    cond = conditioning(cfg, poses, controls, global_cond)
    return normalise_window(cfg, params, poses[:, cfg.tau : cfg.tau + t], cond, flow=flow)[0]


# ------------------------------------------------------------------------------------------ streaming


def initial_state(cfg: MoGlowConfig, initial_poses, initial_controls, global_cond=None, *, flow=None) -> StreamState:
    """Rollout state from the first ``tau`` poses ``(batch, tau, D)`` and the first ``tau + lambda``
    controls ``(batch, tau + lambda, C)``; the conditioners' states start at zero."""
    history = windows.initial_history(cfg, initial_poses, initial_controls, global_cond)
    return _stream_state(_flow(cfg, flow), history)


def _stream_state(f, history: windows.History) -> StreamState:
    return StreamState(f.init_state(None, history.poses.shape[:1], history.poses.dtype), *history)


def _fresh_state_uncached(f, batch: int, dtype):
    return jax.eval_shape(lambda: f.init_state(None, (batch,), dtype))


_fresh_state_cached = functools.lru_cache(maxsize=64)(_fresh_state_uncached)


def _fresh_state(f, batch: int, dtype):
    """The shapes of a fresh rollout state, traced once per flow and batch (the check runs on every frame); a flow
    that cannot be hashed (a conditioner holding arrays) is traced every time."""
    try:
        return _fresh_state_cached(f, batch, dtype)
    except TypeError:
        return _fresh_state_uncached(f, batch, dtype)


def _check_state(cfg: MoGlowConfig, f, state) -> None:
    """A rollout state made for this configuration (from :func:`initial_state` or a previous step)."""
    if not isinstance(state, StreamState):
        raise ValueError(f"MoGlow: state must be a StreamState (moglow.initial_state), got {type(state).__name__}")
    shapes = lambda tree: [tuple(a.shape) for a in jax.tree_util.tree_leaves(tree)]
    b = state.poses.shape[0] if state.poses.ndim == 3 else 1
    want = shapes(_fresh_state(f, b, jnp.dtype(state.poses.dtype)))
    if state.poses.ndim != 3 or state.poses.shape[1:] != (cfg.tau, cfg.pose_dim) or shapes(state.conditioner) != want:
        raise ValueError(f"MoGlow: the state does not belong to this model: poses {tuple(state.poses.shape)}, "
                         f"conditioner state {shapes(state.conditioner)}; expected (batch, {cfg.tau}, {cfg.pose_dim}) "
                         f"and {want}")


def _advance(state: StreamState, conditioner, pose, controls) -> StreamState:
    return StreamState(conditioner, *windows.advance(state.history, pose, controls))


def generation_plan(cfg: MoGlowConfig, params, *, flow=None) -> sequence.Prepared:
    """The flow's parameters laid out for generation, once per set of parameters (a rollout or a streaming loop
    computes it once and passes it to every frame): each flow step's weights as their own arrays, each LU layer's
    inverse matrix, each conditioner's weights split by input (:func:`moglow_jax.flows.sequence.prepare`)."""
    return sequence.prepare(_flow(cfg, flow), params)


def generate_from_latent(cfg: MoGlowConfig, params, state: StreamState, control, z, plan=None, *,
                         flow=None) -> tuple[Array, StreamState]:
    """One frame in the generative direction from a given latent ``z`` ``(batch, D)``.

    ``plan``: the :func:`generation_plan` of ``params``, precomputed by a rollout, None to build one in this call,
    or False for the plain path (the flow's ``forward_step`` on the stacked parameters; the same values).
    """
    f = _flow(cfg, flow)
    _check_state(cfg, f, state)
    control = windows.check_control(cfg, state.history, control)
    z = windows.float_array("MoGlow", "z", z, f"(batch, {cfg.pose_dim})")
    if z.shape != state.poses.shape[:1] + (cfg.pose_dim,):
        raise ValueError(f"MoGlow: z must have shape ({state.poses.shape[0]}, {cfg.pose_dim}), got {z.shape}")
    cond, controls = windows.frame_cond(state.history, control)
    z = z.astype(state.poses.dtype)
    if plan is None:
        plan = generation_plan(cfg, params, flow=flow)
    pose, _, conditioner = f.forward_step(params if plan is False else plan, state.conditioner, z, cond)
    pose = carry_generate(cfg, pose, cond)
    return pose, _advance(state, conditioner, pose, controls)


def _check_temperature(temperature) -> None:
    try:
        value = float(temperature)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return  # traced: the caller vouches for it (sample() checks before tracing)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"MoGlow: temperature must be a finite number >= 0, got {temperature}")


def step(cfg: MoGlowConfig, params, state: StreamState, control, key, temperature=1.0, plan=None, *,
         flow=None, base=None) -> tuple[Array, StreamState]:
    """Streaming generation of one frame: ``control`` is ``c_{t+lambda}`` ``(batch, C)``.

    Draws ``z = temperature * u``, ``u`` from the latent distribution (``base``; None: ``cfg.base_distribution``)
    with ``key`` (exactly 0 at temperature 0), and returns the pose ``(batch, D)`` and the next state. The same
    keys give the same poses as :func:`sample`. A streaming loop passes ``plan = generation_plan(cfg, params)``,
    computed once, to every call.
    """
    _check_temperature(temperature)
    z = _base(cfg, base).sample(key, (state.poses.shape[0], cfg.pose_dim), state.poses.dtype, temperature)
    return generate_from_latent(cfg, params, state, control, z, plan, flow=flow)


def log_prob_step(cfg: MoGlowConfig, params, state: StreamState, pose, control, *,
                  flow=None, base=None) -> tuple[Array, Array, StreamState]:
    """Streaming normalising direction: ``(log p(x_t | past), z_t, next state)`` for one frame."""
    f = _flow(cfg, flow)
    _check_state(cfg, f, state)
    control = windows.check_control(cfg, state.history, control)
    pose = windows.float_array("MoGlow", "pose", pose, f"(batch, {cfg.pose_dim})")
    if pose.shape != state.poses.shape[:1] + (cfg.pose_dim,):
        raise ValueError(f"MoGlow: pose must have shape ({state.poses.shape[0]}, {cfg.pose_dim}), got {pose.shape}")
    cond, controls = windows.frame_cond(state.history, control)
    y, carry_log_det = carry_normalise(cfg, pose, cond)
    z, log_det, conditioner = f.inverse_step(params, state.conditioner, y, cond)
    return _base(cfg, base).log_prob(z) + log_det + carry_log_det, z, _advance(state, conditioner, pose, controls)


# ------------------------------------------------------------------------------------------- sampling


def sample_from_latents(cfg: MoGlowConfig, params, latents, controls, initial_poses, global_cond=None, *,
                        flow=None) -> Array:
    """Decode given per-frame latents ``(batch, frames, D)`` autoregressively: ``(batch, frames, D)``."""
    latents = windows.float_array("MoGlow", "latents", latents, f"(batch, frames, {cfg.pose_dim})")
    if latents.ndim != 3 or latents.shape[-1] != cfg.pose_dim:
        raise ValueError(f"MoGlow: latents must have shape (batch, frames, {cfg.pose_dim}), got {latents.shape}")
    history, future = windows.rollout_inputs(cfg, controls, initial_poses, latents.shape[1], global_cond)
    if latents.shape[0] != history.poses.shape[0]:
        raise ValueError(f"MoGlow: latents batch {latents.shape[0]} != initial_poses batch {history.poses.shape[0]}")
    f = _flow(cfg, flow)
    plan = generation_plan(cfg, params, flow=flow)

    def body(state, xs):
        control, z = xs
        pose, state = generate_from_latent(cfg, params, state, control, z, plan, flow=flow)
        return state, pose

    _, poses = lax.scan(body, _stream_state(f, history), (future, jnp.swapaxes(latents, 0, 1)))
    return jnp.swapaxes(poses, 0, 1)


def sample(cfg: MoGlowConfig, params, key, controls, initial_poses, temperature=1.0, num_frames: int | None = None,
           global_cond=None, *, flow=None, base=None) -> Array:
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
    f = _flow(cfg, flow)
    keys = jax.random.split(key, num_frames)
    plan = generation_plan(cfg, params, flow=flow)

    def body(state, xs):
        control, k = xs
        pose, state = step(cfg, params, state, control, k, temperature, plan, flow=flow, base=base)
        return state, pose

    _, poses = lax.scan(body, _stream_state(f, history), (future, keys))
    return jnp.swapaxes(poses, 0, 1)


def make_sampler(cfg: MoGlowConfig, num_frames: int, *, flow=None, base=None):
    """A jit-compiled ``sampler(params, key, controls, initial_poses, temperature, global_cond=None)``; the same
    keys give the same poses as :func:`sample` (the temperature is passed in the poses' dtype).

    The temperature is checked in Python before the (traced) call, so a negative value is an error.
    """
    compiled = jax.jit(lambda p, k, c, x0, t, g: sample(cfg, p, k, c, x0, t, num_frames, g, flow=flow, base=base))

    def sampler(params, key, controls, initial_poses, temperature=1.0, global_cond=None):
        _check_temperature(temperature)
        initial_poses = jnp.asarray(initial_poses)
        return compiled(params, key, controls, initial_poses, jnp.asarray(temperature, initial_poses.dtype), global_cond)

    return sampler
