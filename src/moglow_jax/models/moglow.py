"""MoGlow: an autoregressive, LSTM-conditioned Glow over poses (Henter, Alexanderson & Beskow, 2020).

Model, for frames ``t`` of a sequence of poses ``x_t`` (dim ``D``) and controls ``c_t`` (dim ``C``)::

    p(x | c) = prod_t p(x_t | x_{t-tau:t-1}, c_{t-tau:t+lambda}, h_t)

Each frame has its own Glow flow of ``K`` steps (actnorm, LU linear, affine coupling) over
``x_t``, with a standard normal prior. The conditioning vector of frame ``t`` is
``cond_t = concat(x_{t-tau}, ..., x_{t-1}, c_{t-tau}, ..., c_{t+lambda}, g)`` (oldest first; ``g`` an
optional global vector such as a style). The coupling network of step ``k`` reads
``concat(z_lo, cond_t)`` (``z_lo``: the ``D // 2`` pass-through channels) through its own recurrent
network (2-layer LSTM by default) whose state carries across time, then a zero-initialised linear layer
giving shift (even outputs) and raw scale (odd outputs).

Windows: ``poses`` and ``controls`` of ``N`` frames predict frames ``tau .. N - 1 - lambda``
(``T = N - tau - lambda`` frames); recurrent states start at zero at the first predicted frame.

Units: whatever the data pipeline gives (normalised features); see :mod:`moglow_jax.data`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..flows.actnorm import ActNorm
from ..flows.coupling import affine_generate, affine_normalise
from ..flows.distrax_interop import standard_normal_log_prob
from ..flows.linear import LULinear  # noqa: F401  (re-exported for tests)
from . import recurrent, temporal_conv

Array = jax.Array


@dataclass(frozen=True)
class MoGlowConfig:
    """Static configuration of a MoGlow model (hashable; the parameters live in a pytree)."""

    pose_dim: int = 63
    control_dim: int = 3
    tau: int = 10
    lookahead: int = 0
    num_steps: int = 16
    hidden: int = 512
    num_layers: int = 2
    dropout: float = 0.7
    network: recurrent.Kind = "lstm"
    two_biases: bool = True
    scale_kind: Literal["sigmoid", "exp", "additive"] = "sigmoid"
    global_dim: int = 0
    #: How training evaluates a window: ``sequential`` (default) scans the K steps and, inside each, the
    #: time; ``wavefront`` runs one loop of ``T + K - 1`` iterations in which every flow step advances one
    #: frame at once (step k on frame i - k), batching the K steps' cells into batched matrix products.
    #: Both compute the same function (a test pins it). On the 2-core CPU the wavefront measured slower
    #: (benchmarks/README.md); it has K*layers times fewer loop iterations, which may pay on accelerators.
    schedule: Literal["wavefront", "sequential"] = "sequential"
    #: Rematerialise the wavefront body in the backward pass, saving only matrix-product outputs
    #: (``jax.checkpoint`` with ``dots_saveable``): less memory for a little recomputed elementwise work.
    remat: bool = False

    def __post_init__(self):
        for name in ("pose_dim", "control_dim", "num_steps", "hidden", "num_layers"):
            if getattr(self, name) < 1:
                raise ValueError(f"MoGlowConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.tau < 0 or self.lookahead < 0 or self.global_dim < 0:
            raise ValueError("MoGlowConfig: tau, lookahead and global_dim must be >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"MoGlowConfig.dropout must be in [0, 1), got {self.dropout}")
        if self.network not in recurrent.GATES:
            raise ValueError(f"MoGlowConfig.network must be one of {sorted(recurrent.GATES)}, got {self.network!r}")
        if self.schedule not in ("wavefront", "sequential"):
            raise ValueError(f"MoGlowConfig.schedule must be 'wavefront' or 'sequential', got {self.schedule!r}")

    @property
    def split(self) -> int:
        return self.pose_dim // 2

    @property
    def cond_dim(self) -> int:
        return self.tau * self.pose_dim + (self.tau + self.lookahead + 1) * self.control_dim + self.global_dim

    @property
    def out_dim(self) -> int:
        d_b = self.pose_dim - self.split
        return d_b if self.scale_kind == "additive" else 2 * d_b

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, MoGlowConfig] = {
    "paper": MoGlowConfig(),
    "small": MoGlowConfig(num_steps=8, hidden=128, dropout=0.7),
    # From the settings study on the validation split (experiments/locomotion/README.md): the temporal
    # convolution (64-frame receptive field) without data dropout reached the best validation NLL and the
    # smoothest motion per CPU-hour.
    "cpu": MoGlowConfig(num_steps=8, hidden=128, num_layers=6, network="tcn", dropout=0.0),
    "demo": MoGlowConfig(num_steps=4, hidden=64, num_layers=6, network="tcn", dropout=0.0),
    "tiny": MoGlowConfig(num_steps=2, hidden=16, dropout=0.5),
}


def preset(name: str, **overrides) -> MoGlowConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown MoGlow preset {name!r}; choose from {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)


class StreamState(NamedTuple):
    """Carry of the autoregressive rollout (a pytree).

    ``h``, ``c``: recurrent states, ``(K, layers, batch, hidden)`` (``tcn``: ``h`` holds each step's past
    activations, ``(K, 2^layers - 1, batch, hidden)``, and ``c`` is empty); ``poses``: the last ``tau`` poses,
    ``(batch, tau, D)``; ``controls``: the last ``tau + lambda`` controls, ``(batch, tau + lambda, C)``;
    ``global_cond``: ``(batch, G)``.
    """

    h: Array
    c: Array
    poses: Array
    controls: Array
    global_cond: Array


# --------------------------------------------------------------------------------------------- checks


def _float_array(name: str, value, shape_desc: str) -> Array:
    value = jnp.asarray(value)
    if not jnp.issubdtype(value.dtype, jnp.floating):
        raise ValueError(f"MoGlow: {name} must be floating point with shape {shape_desc}, got dtype {value.dtype}")
    return value


def _check_window(cfg: MoGlowConfig, poses, controls, global_cond):
    poses = _float_array("poses", poses, f"(batch, frames, {cfg.pose_dim})")
    controls = _float_array("controls", controls, f"(batch, frames, {cfg.control_dim})")
    if poses.ndim != 3 or poses.shape[-1] != cfg.pose_dim:
        raise ValueError(f"MoGlow: poses must have shape (batch, frames, {cfg.pose_dim}), got {poses.shape}")
    if controls.ndim != 3 or controls.shape[-1] != cfg.control_dim:
        raise ValueError(f"MoGlow: controls must have shape (batch, frames, {cfg.control_dim}), got {controls.shape}")
    if controls.shape[:2] != poses.shape[:2]:
        raise ValueError(
            f"MoGlow: controls {controls.shape} must cover the same (batch, frames) as poses {poses.shape}"
        )
    if poses.shape[1] < cfg.tau + cfg.lookahead + 1:
        raise ValueError(
            f"MoGlow: a window needs at least tau + lookahead + 1 = {cfg.tau + cfg.lookahead + 1} frames, "
            f"got {poses.shape[1]}"
        )
    return poses, controls, _check_global(cfg, global_cond, poses.shape[0])


def _check_global(cfg: MoGlowConfig, global_cond, batch: int) -> Array:
    if cfg.global_dim == 0:
        if global_cond is not None:
            raise ValueError("MoGlow: global_cond given but the model has global_dim=0")
        return jnp.zeros((batch, 0), jnp.float32)
    if global_cond is None:
        raise ValueError(f"MoGlow: this model needs global_cond of shape ({batch}, {cfg.global_dim})")
    global_cond = _float_array("global_cond", global_cond, f"(batch, {cfg.global_dim})")
    if global_cond.shape != (batch, cfg.global_dim):
        raise ValueError(f"MoGlow: global_cond must have shape ({batch}, {cfg.global_dim}), got {global_cond.shape}")
    return global_cond


# ----------------------------------------------------------------------------------------- building


def conditioning(cfg: MoGlowConfig, poses: Array, controls: Array, global_cond: Array, pose_keep=None) -> Array:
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


def _first_projection(cfg: MoGlowConfig, net, z_a: Array, cond: Array, cond_is_data: bool = False) -> Array:
    """Layer-0 input projection ``concat(z_a, cond) @ w_ih + b_ih`` without building the concatenation.

    For the LSTM (whose layer has a hand-written backward and so no forward mode anyway) the products take
    :func:`recurrent.project`'s reverse-mode rule; ``cond_is_data``: ``cond`` takes no gradient (training stops
    it: controls and past poses are data), so :func:`recurrent.project_data` forms only its weight gradient,
    never ``g @ w_c^T``. The GRU and feed-forward networks keep plain products (forward mode works for them)."""
    w = net[0]["w_ih"]
    if cfg.network != "lstm":
        return z_a @ w[: cfg.split] + cond @ w[cfg.split :] + net[0]["b_ih"]
    cond_projection = recurrent.project_data if cond_is_data else recurrent.project
    return recurrent.project(z_a, w[: cfg.split]) + cond_projection(cond, w[cfg.split :]) + net[0]["b_ih"]


def init(cfg: MoGlowConfig, key: Array, poses: Array, controls: Array, global_cond=None, dtype=jnp.float32):
    """Parameters, with every actnorm initialised from the predicted frames of this batch of windows.

    Fresh couplings output zero (identity shift, constant scale), so the data flows through the steps
    in the normalising order at init.
    """
    poses, controls, global_cond = _check_window(cfg, poses, controls, global_cond)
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

    _, params = lax.scan(body, x, jax.random.split(key, cfg.num_steps))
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


def _normalise_window(cfg: MoGlowConfig, params, x: Array, cond: Array, cond_is_data: bool = False):
    """``cond_is_data``: the caller has stopped ``cond``'s gradient (see :func:`_first_projection`)."""
    if cfg.schedule == "wavefront" and cfg.network in ("lstm", "gru"):
        return _normalise_window_wavefront(cfg, params, x, cond)
    return _normalise_window_sequential(cfg, params, x, cond, cond_is_data)


def _normalise_window_wavefront(cfg: MoGlowConfig, params, x: Array, cond: Array):
    """The K steps over all frames as a wavefront: iteration ``i`` runs step ``k`` on frame ``i - k`` for all
    k at once. Step k's frame t needs step k-1's output at frame t (made at iteration i-1) and its own
    recurrent state at frame t-1 (also iteration i-1), so T + K - 1 iterations suffice; each batches the K
    steps' actnorm, LU map, recurrent cells and coupling into batched matrix products."""
    b, t_len, d = x.shape
    k_steps, split = cfg.num_steps, cfg.split
    an, net, out = params["actnorm"], params["net"], params["out"]
    w = jax.vmap(LULinear(d).weight)(params["linear"])  # (K, D, D), once per call
    lu_ld = jnp.sum(params["linear"]["log_abs_s"], axis=-1)  # (K,)
    an_ld = jnp.sum(an["logs"], axis=-1)
    # Biases broadcast over the batch axis of (K, B, features) activations.
    layers = [{n: (v[:, None, :] if v.ndim == 2 else v) for n, v in layer.items()} for layer in net]
    w0 = layers[0]["w_ih"]
    w_a, w_c = w0[:, :split], w0[:, split:]
    x_t = jnp.swapaxes(x, 0, 1)  # (T, B, D)
    cond_t = jnp.swapaxes(cond, 0, 1)  # (T, B, Dc)
    steps = jnp.arange(k_steps)
    hidden = cfg.hidden
    n_layers = len(net)
    zeros = jnp.zeros((k_steps, n_layers, b, hidden), x.dtype)

    def body(carry, i):
        prev, h, c = carry
        frame = jnp.clip(i - steps, 0, t_len - 1)  # the frame each step works on
        valid = ((i - steps) >= 0) & ((i - steps) < t_len)
        inp = jnp.concatenate([x_t[jnp.minimum(i, t_len - 1)][None], prev[:-1]], axis=0)  # (K, B, D)
        y = (inp + an["bias"][:, None, :]) * jnp.exp(an["logs"])[:, None, :]
        y = jnp.einsum("kbd,ked->kbe", y, w)
        z_a, x_b = y[..., :split], y[..., split:]
        gx = z_a @ w_a + jnp.einsum("kbc,kcg->kbg", cond_t[frame], w_c) + layers[0]["b_ih"]
        new_h, new_c = [], []
        for layer, p in enumerate(layers):
            if layer > 0:
                gx = below @ p["w_ih"] + p["b_ih"]
            hl, cl = recurrent._cell(cfg.network, p, gx, h[:, layer], c[:, layer])
            new_h.append(hl)
            new_c.append(cl)
            below = hl
        h_out = below @ out["w"] + out["b"][:, None, :]
        z_b, ld3 = affine_normalise(x_b, h_out, cfg.scale_kind)
        y = jnp.concatenate([z_a, z_b], axis=-1)
        keep = valid[:, None, None, None]
        h = jnp.where(keep, jnp.stack(new_h, axis=1), h)
        c = jnp.where(keep, jnp.stack(new_c, axis=1), c)
        ld = ld3 + (an_ld + lu_ld)[:, None]
        return (y, h, c), (y[-1], ld)

    if cfg.remat:
        body = jax.checkpoint(body, policy=jax.checkpoint_policies.dots_saveable)
    init = (jnp.zeros((k_steps, b, d), x.dtype), zeros, zeros)
    _, (z_seq, ld_seq) = lax.scan(body, init, jnp.arange(t_len + k_steps - 1))
    z = jnp.swapaxes(z_seq[k_steps - 1 :], 0, 1)  # frame t leaves the last step at iteration t + K - 1
    idx = jnp.arange(t_len)[:, None] + steps[None, :]
    log_det = jnp.sum(ld_seq[idx, steps[None, :]], axis=1)  # (T, B)
    return z, jnp.swapaxes(log_det, 0, 1)


def _normalise_window_sequential(cfg: MoGlowConfig, params, x: Array, cond: Array, cond_is_data: bool = False):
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
        h = recurrent.run_sequence(cfg.network, p["net"], _first_projection(cfg, p["net"], z_a, cond, cond_is_data),
                                     time_major=True)
        z_b, ld3 = affine_normalise(x_b, h @ p["out"]["w"] + p["out"]["b"], cfg.scale_kind)
        return (jnp.concatenate([z_a, z_b], axis=-1), log_det + ld1 + ld2 + ld3), None

    (z, log_det), _ = lax.scan(body, (x, jnp.zeros(x.shape[:-1], x.dtype)), params)
    return jnp.swapaxes(z, 0, 1), jnp.swapaxes(log_det, 0, 1)


def dropout_mask(cfg: MoGlowConfig, key, batch: int, frames: int) -> Array:
    """Data dropout: ``(batch, T, tau)`` booleans, False (drop) with probability ``cfg.dropout`` for each
    past-pose slot of each predicted frame of windows of ``frames`` frames."""
    t = frames - cfg.tau - cfg.lookahead
    return jax.random.bernoulli(key, 1.0 - cfg.dropout, (batch, t, cfg.tau))


def frame_log_likelihood(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, dropout_key=None, pose_keep=None):
    """``log p(x_t | ...)`` in nats for every predicted frame, ``(batch, T)``.

    Training mode: ``dropout_key`` (each past-pose slot of each frame zeroed with probability
    ``cfg.dropout``) or an explicit ``pose_keep`` mask from :func:`dropout_mask`. Neither (default):
    evaluation, no dropout.
    """
    poses, controls, global_cond = _check_window(cfg, poses, controls, global_cond)
    b, n, _ = poses.shape
    t = n - cfg.tau - cfg.lookahead
    keep = pose_keep
    if keep is None and dropout_key is not None and cfg.dropout > 0 and cfg.tau > 0:
        keep = dropout_mask(cfg, dropout_key, b, n)
    cond = lax.stop_gradient(conditioning(cfg, poses, controls, global_cond, keep))
    x = poses[:, cfg.tau : cfg.tau + t]
    z, log_det = _normalise_window(cfg, params, x, cond, cond_is_data=True)
    return standard_normal_log_prob(z) + log_det


def nll(cfg: MoGlowConfig, params, poses, controls, global_cond=None, *, dropout_key=None, pose_keep=None) -> Array:
    """Mean negative log-likelihood in nats per dimension (the training loss)."""
    ll = frame_log_likelihood(cfg, params, poses, controls, global_cond, dropout_key=dropout_key, pose_keep=pose_keep)
    return -jnp.mean(ll) / cfg.pose_dim


def nats_per_dim_to_bits_per_frame(nats_per_dim, pose_dim: int):
    return nats_per_dim * pose_dim / math.log(2.0)


def encode(cfg: MoGlowConfig, params, poses, controls, global_cond=None) -> Array:
    """The latent ``z`` of every predicted frame, ``(batch, T, D)`` (teacher-forced, no dropout)."""
    poses, controls, global_cond = _check_window(cfg, poses, controls, global_cond)
    t = poses.shape[1] - cfg.tau - cfg.lookahead
    cond = conditioning(cfg, poses, controls, global_cond)
    return _normalise_window(cfg, params, poses[:, cfg.tau : cfg.tau + t], cond)[0]


# ------------------------------------------------------------------------------------------ streaming


def initial_state(cfg: MoGlowConfig, initial_poses, initial_controls, global_cond=None) -> StreamState:
    """Rollout state from the first ``tau`` poses ``(batch, tau, D)`` and the first ``tau + lambda``
    controls ``(batch, tau + lambda, C)``; recurrent states start at zero."""
    initial_poses = _float_array("initial_poses", initial_poses, f"(batch, {cfg.tau}, {cfg.pose_dim})")
    initial_controls = _float_array("initial_controls", initial_controls, f"(batch, {cfg.tau + cfg.lookahead}, {cfg.control_dim})")
    if initial_poses.ndim != 3 or initial_poses.shape[1:] != (cfg.tau, cfg.pose_dim):
        raise ValueError(f"MoGlow: initial_poses must have shape (batch, {cfg.tau}, {cfg.pose_dim}), got {initial_poses.shape}")
    b = initial_poses.shape[0]
    want = (b, cfg.tau + cfg.lookahead, cfg.control_dim)
    if initial_controls.shape != want:
        raise ValueError(f"MoGlow: initial_controls must have shape {want} (tau + lookahead frames), got {initial_controls.shape}")
    g = _check_global(cfg, global_cond, b)
    h, c = recurrent.zero_state(cfg.network, cfg.num_layers, b, cfg.hidden, initial_poses.dtype)
    stack = lambda a: jnp.broadcast_to(a, (cfg.num_steps,) + a.shape)
    return StreamState(stack(h), stack(c), initial_poses, initial_controls, g)


def _frame_cond(cfg: MoGlowConfig, state: StreamState, control: Array) -> tuple[Array, Array]:
    """``cond_t`` from the state and the newest control ``c_{t+lambda}``; returns (cond, control window)."""
    window = jnp.concatenate([state.controls, control[:, None, :].astype(state.controls.dtype)], axis=1)
    b = window.shape[0]
    cond = jnp.concatenate(
        [state.poses.reshape(b, -1), window.reshape(b, -1), state.global_cond.astype(window.dtype)], axis=-1
    )
    return cond, window[:, 1:]


def _advance(cfg: MoGlowConfig, state: StreamState, h, c, pose, controls) -> StreamState:
    poses = jnp.concatenate([state.poses[:, 1:], pose[:, None, :]], axis=1) if cfg.tau else state.poses
    return StreamState(h, c, poses, controls, state.global_cond)


def _check_control(cfg: MoGlowConfig, state: StreamState, control) -> Array:
    control = _float_array("control", control, f"(batch, {cfg.control_dim})")
    if control.shape != (state.poses.shape[0], cfg.control_dim):
        raise ValueError(f"MoGlow: control must have shape ({state.poses.shape[0]}, {cfg.control_dim}), got {control.shape}")
    return control


def inverse_linear_weights(cfg: MoGlowConfig, params) -> Array:
    """``M_k`` with ``x = z @ M_k`` equal to step k's generative LU map ``W_k^{-1} z``: ``(K, D, D)``,
    by the layer's own triangular solves applied to the identity. A rollout computes it once, not per frame."""
    eye = jnp.eye(cfg.pose_dim, dtype=params["linear"]["lower"].dtype)
    return jax.vmap(lambda p: LULinear(cfg.pose_dim).forward(p, eye)[0])(params["linear"])


#: Largest batch whose generation step computes the conditioning and recurrent products of all K steps before
#: the flow-step loop; larger batches compute them per step inside it.
_HOIST_MAX_BATCH = 8


class GenerationPlan(NamedTuple):
    """Constants of the generative direction, laid out once per set of parameters (:func:`generation_plan`).

    ``cond_weights``: ``(cond_dim, K*G*H)``, the conditioning rows of every step's first-layer input weights side
    by side, so one product per frame projects ``cond_t`` for all K steps. ``steps``: a tuple of K pytrees, step
    k's own weights as separate arrays (``actnorm``; ``inverse``, :func:`inverse_linear_weights`; ``pass``, the
    pass-through rows of the first layer and its bias; ``cond``, its conditioning rows; ``recurrent``, each
    layer's ``w_hh`` and ``b_hh``; ``upper``, the input weights of layers above the first; ``out``). The flow-step loop picks step k's arrays
    with ``lax.switch``: slicing step k out of a stacked weight inside the loop copies it, which at batch 1 cost
    more than the product itself (6.0 ms against 2.0 ms for sixteen ``(1, 512) @ (512, 2048)`` products).
    """

    cond_weights: Array
    steps: tuple


def _recurrent_bias(layer) -> Array:
    """``b_hh`` of a recurrent layer, zeros for a layer that keeps one bias (``two_biases=False``)."""
    return layer.get("b_hh", jnp.zeros_like(layer["b_ih"]))


def generation_plan(cfg: MoGlowConfig, params) -> GenerationPlan:
    """Per-parameter constants for :func:`step` and :func:`generate_from_latent`; a rollout or a streaming
    loop computes it once (copies of the weights the flow-step loop reads, laid out per step) and reuses it."""
    net = params["net"]
    w = net[0]["w_ih"]  # (K, split + cond_dim, G*H)
    k_steps, _, gh = w.shape
    cond_w = jnp.moveaxis(w[:, cfg.split :], 0, 1).reshape(cfg.cond_dim, k_steps * gh)
    stacked = {  # every entry (K, ...); unstacked below into one pytree per step
        "actnorm": params["actnorm"],
        "inverse": inverse_linear_weights(cfg, params),
        "pass": {"w": w[:, : cfg.split], "b": net[0]["b_ih"]},
        "cond": w[:, cfg.split :],
        "recurrent": ([{"w_hh": layer["w_hh"], "b_hh": _recurrent_bias(layer)} for layer in net]
                      if cfg.network in ("lstm", "gru") else []),
        "upper": [{k: v for k, v in layer.items() if k not in ("w_hh", "b_hh")} for layer in net[1:]],
        "out": params["out"],
    }
    steps = tuple(jax.tree_util.tree_map(lambda a, k=k: a[k], stacked) for k in range(k_steps))
    return GenerationPlan(cond_w, steps)


def _generate_step(cfg: MoGlowConfig, w, z, cond, cond_proj, rec_proj, h, c):
    """Flow step k in the generative direction, ``w`` its weights from :class:`GenerationPlan`. ``cond_proj``:
    ``cond_t @ W_cond_k``, or None to compute it from ``cond``; ``rec_proj``: ``(layers, batch, G*H)``
    recurrent products, or None to compute them."""
    z_a, z_b = z[:, : cfg.split], z[:, cfg.split :]
    gx = z_a @ w["pass"]["w"] + w["pass"]["b"] + (cond @ w["cond"] if cond_proj is None else cond_proj)
    if cfg.network == "ff":
        below = jax.nn.relu(jax.nn.relu(gx) @ w["upper"][0]["w_ih"] + w["upper"][0]["b_ih"])
    elif cfg.network in recurrent.CONVOLUTIONS:
        below, h = temporal_conv.step(w["upper"], gx, h)
    else:
        new_h, new_c = [], []
        for layer in range(cfg.num_layers):
            if layer > 0:
                gx = below @ w["upper"][layer - 1]["w_ih"] + w["upper"][layer - 1]["b_ih"]
            rec = w["recurrent"][layer]
            gh = rec_proj[layer] if rec_proj is not None else h[layer] @ rec["w_hh"] + rec["b_hh"]
            below, cl = recurrent.cell_from_gates(cfg.network, gx, gh, h[layer], c[layer])
            new_h.append(below)
            new_c.append(cl)
        h, c = jnp.stack(new_h), jnp.stack(new_c)
    x_b, _ = affine_generate(z_b, below @ w["out"]["w"] + w["out"]["b"], cfg.scale_kind)
    x = jnp.concatenate([z_a, x_b], axis=-1) @ w["inverse"]
    x, _ = ActNorm(cfg.pose_dim).forward(w["actnorm"], x)
    return x, (h, c)


def generate_from_latent(cfg: MoGlowConfig, params, state: StreamState, control, z, plan: GenerationPlan | None = None) -> tuple[Array, StreamState]:
    """One frame in the generative direction from a given latent ``z`` ``(batch, D)``.

    ``plan``: :func:`generation_plan`, precomputed by a rollout (else built in this call).

    The flow steps run from K-1 down to 0 and each needs the previous one's output, but a frame's
    conditioning projection and every recurrent layer's ``h_{t-1} @ w_hh`` do not. For batches up to
    ``_HOIST_MAX_BATCH`` they are computed for all K steps before the loop (one product with the side-by-side
    conditioning weights, one batched product over the ``w_hh`` stacks), which keeps the batch-1 case near the
    bound of reading the weights once; larger batches, bound by arithmetic, compute them per step inside the
    loop, where per-step products measured faster. Inside the loop, step k's weights are its own arrays from
    the plan, chosen by ``lax.switch`` (no per-step copy of a slice of a stacked weight).
    """
    control = _check_control(cfg, state, control)
    cond, controls = _frame_cond(cfg, state, control)
    if plan is None:
        plan = generation_plan(cfg, params)
    net = params["net"]
    b, k_steps = cond.shape[0], cfg.num_steps
    gh = net[0]["b_ih"].shape[-1]
    small = b <= _HOIST_MAX_BATCH
    cond_proj, rec_proj = None, None
    if small:
        cond_proj = jnp.swapaxes((cond @ plan.cond_weights).reshape(b, k_steps, gh), 0, 1)  # (K, batch, G*H)
    if small and cfg.network in ("lstm", "gru"):
        rec_proj = jnp.stack([jnp.einsum("kbh,khg->kbg", state.h[:, l], layer["w_hh"]) + _recurrent_bias(layer)[:, None, :]
                              for l, layer in enumerate(net)], axis=1)  # (K, layers, batch, G*H)
    branches = [lambda *a, w=w: _generate_step(cfg, w, *a) for w in plan.steps]

    def body(z, xs):
        k, c_proj, r_proj, h, c = xs
        return lax.switch(k, branches, z, cond, c_proj, r_proj, h, c)

    xs = (jnp.arange(k_steps), cond_proj, rec_proj, state.h, state.c)
    pose, (h, c) = lax.scan(body, z.astype(state.poses.dtype), xs, reverse=True)
    return pose, _advance(cfg, state, h, c, pose, controls)


def _check_temperature(temperature) -> None:
    try:
        value = float(temperature)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return  # traced: the caller vouches for it (sample() checks before tracing)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"MoGlow: temperature must be a finite number >= 0, got {temperature}")


def step(cfg: MoGlowConfig, params, state: StreamState, control, key, temperature=1.0, plan: GenerationPlan | None = None) -> tuple[Array, StreamState]:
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
    control = _check_control(cfg, state, control)
    cond, controls = _frame_cond(cfg, state, control)
    actnorm, linear = ActNorm(cfg.pose_dim), LULinear(cfg.pose_dim)

    def body(carry, xs):
        x, log_det = carry
        p, h, c = xs
        x, ld1 = actnorm.inverse(p["actnorm"], x)
        x, ld2 = linear.inverse(p["linear"], x)
        z_a, x_b = x[:, : cfg.split], x[:, cfg.split :]
        top, (h, c) = recurrent.run_step(cfg.network, p["net"], _first_projection(cfg, p["net"], z_a, cond), (h, c))
        z_b, ld3 = affine_normalise(x_b, top @ p["out"]["w"] + p["out"]["b"], cfg.scale_kind)
        return (jnp.concatenate([z_a, z_b], axis=-1), log_det + ld1 + ld2 + ld3), (h, c)

    zero = jnp.zeros(pose.shape[:1], pose.dtype)
    (z, log_det), (h, c) = lax.scan(body, (pose, zero), (params, state.h, state.c))
    return standard_normal_log_prob(z) + log_det, z, _advance(cfg, state, h, c, pose, controls)


# ------------------------------------------------------------------------------------------- sampling


def _rollout_inputs(cfg: MoGlowConfig, controls, initial_poses, num_frames: int, global_cond):
    controls = _float_array("controls", controls, f"(batch, tau + num_frames + lookahead, {cfg.control_dim})")
    need = cfg.tau + num_frames + cfg.lookahead
    if controls.ndim != 3 or controls.shape[-1] != cfg.control_dim:
        raise ValueError(f"MoGlow: controls must have shape (batch, frames, {cfg.control_dim}), got {controls.shape}")
    if controls.shape[1] < need:
        raise ValueError(
            f"MoGlow: {num_frames} frames need tau + num_frames + lookahead = {need} controls per character "
            f"(the first tau go with initial_poses), got {controls.shape[1]}"
        )
    state = initial_state(cfg, initial_poses, controls[:, : cfg.tau + cfg.lookahead], global_cond)
    if controls.shape[0] != state.poses.shape[0]:
        raise ValueError(f"MoGlow: controls batch {controls.shape[0]} != initial_poses batch {state.poses.shape[0]}")
    future = jnp.swapaxes(controls[:, cfg.tau + cfg.lookahead : need], 0, 1)  # (frames, batch, C)
    return state, future


def sample_from_latents(cfg: MoGlowConfig, params, latents, controls, initial_poses, global_cond=None) -> Array:
    """Decode given per-frame latents ``(batch, frames, D)`` autoregressively: ``(batch, frames, D)``."""
    latents = _float_array("latents", latents, f"(batch, frames, {cfg.pose_dim})")
    state, future = _rollout_inputs(cfg, controls, initial_poses, latents.shape[1], global_cond)
    plan = generation_plan(cfg, params)

    def body(state, xs):
        control, z = xs
        pose, state = generate_from_latent(cfg, params, state, control, z, plan)
        return state, pose

    _, poses = lax.scan(body, state, (future, jnp.swapaxes(latents, 0, 1)))
    return jnp.swapaxes(poses, 0, 1)


def sample(cfg: MoGlowConfig, params, key, controls, initial_poses, temperature=1.0, num_frames: int | None = None, global_cond=None) -> Array:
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
    state, future = _rollout_inputs(cfg, controls, initial_poses, num_frames, global_cond)
    keys = jax.random.split(key, num_frames)
    plan = generation_plan(cfg, params)

    def body(state, xs):
        control, k = xs
        pose, state = step(cfg, params, state, control, k, temperature, plan)
        return state, pose

    _, poses = lax.scan(body, state, (future, keys))
    return jnp.swapaxes(poses, 0, 1)


def make_sampler(cfg: MoGlowConfig, num_frames: int):
    """A jit-compiled ``sampler(params, key, controls, initial_poses, temperature, global_cond=None)``.

    The temperature is checked in Python before the (traced) call, so a negative value is an error.
    """
    compiled = jax.jit(lambda p, k, c, x0, t, g: sample(cfg, p, k, c, x0, t, num_frames, g))

    def sampler(params, key, controls, initial_poses, temperature=1.0, global_cond=None):
        _check_temperature(temperature)
        return compiled(params, key, controls, initial_poses, jnp.asarray(temperature, jnp.float32), global_cond)

    return sampler
