"""The paper's fixed-length model: a multi-scale convolutional Glow over a whole window of poses,
conditioned on the window's control sequence.

Input: poses ``x`` ``(batch, T, D)`` and controls ``c`` ``(batch, T, C)``; ``T`` a multiple of ``2^(L-1)``.
Architecture (normalising direction), for blocks ``l = 0 .. L-1``:

* ``K`` steps of actnorm, an invertible 1x1 convolution (the LU linear map at every frame) and an affine
  coupling whose network is a temporal convolution: frame ``t`` sees the pass-through half and the
  controls at frames ``t-1, t, t+1`` (one width-3 convolution, then two width-1 layers, the last
  zero-initialised; same-padding with zeros; scale chosen by ``scale_kind``, see below);
* between blocks: a **split** factors ``D_l // 2`` channels out to a Gaussian prior whose mean and
  log-scale come from a zero-initialised width-3 convolution of the remaining channels and the controls
  (Glow's learned prior; the log-scale soft-clamped to ``(-prior_clamp, prior_clamp)``), then a **squeeze**
  folds two consecutive frames into the channels
  (``(T, D) -> (T/2, 2D)``; the controls are folded the same way);
* after the last block the remaining channels have a prior conditioned on the (squeezed) controls.

``log p(x | c) = sum of the priors' log-densities + sum of the log-determinants`` (exact).
:func:`encode` maps ``x`` to standardised latents ``eps`` (each factored-out part divided by its prior's
scale after subtracting its mean), a bijection whose log-determinant includes the priors' scales, so
``log p(x | c) = log N(eps; 0, I) + log_det``.

Bounded scales. Generation divides by every coupling's scale and multiplies by every prior's ``exp(log-scale)``.
With Glow's ``sigmoid(raw + 2) + 1e-6`` scale (``scale_kind="sigmoid"``) and an unbounded prior log-scale, one
latent draw that pushes a coupling network outside the inputs it was trained on can drive a scale towards
1e-6 (a million-fold expansion in one step) and the next prior's log-scale into the hundreds, and the sample
overflows. The default couplings use ``log_scale = clamp * tanh(raw / clamp)`` (``scale_kind="exp"``) and the
priors ``prior_clamp * tanh(log_scale / prior_clamp)``, so no step can expand a sample by more than ``e^clamp``
and no prior by more than ``e^prior_clamp``. Runs saved before these settings existed load with the unbounded
forms (``scale_kind="sigmoid"``, ``prior_clamp=0``), which they were trained with.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp

from ..flows.base import standard_normal_log_prob
from ..flows.coupling import AffineCoupling
from ..flows.glow import glow
from ..flows.multiscale import LearnedPrior, Level, MultiScale
from ..flows.window_conv import WindowConv

Array = jax.Array


@dataclass(frozen=True)
class FixedGlowConfig:
    pose_dim: int = 63
    control_dim: int = 3
    num_levels: int = 4
    flow_steps: int = 32
    hidden: int = 512
    window: int = 64  # frames per window (20 fps)
    scale_kind: str = "exp"  # the couplings' scale (flows.coupling.coupling_scale): "exp" (bounded) or "sigmoid"
    clamp: float = 2.0  # bound of the couplings' log-scale with scale_kind="exp"
    prior_clamp: float = 3.0  # bound of the priors' log-scale; 0: unbounded

    #: What a saved configuration without these keys was trained with.
    LEGACY = {"scale_kind": "sigmoid", "prior_clamp": 0.0}

    def __post_init__(self):
        if self.num_levels < 1 or self.flow_steps < 1 or self.hidden < 1:
            raise ValueError("FixedGlowConfig: num_levels, flow_steps and hidden must be >= 1")
        if self.scale_kind not in ("exp", "sigmoid"):
            raise ValueError(f"FixedGlowConfig: scale_kind must be 'exp' or 'sigmoid', got {self.scale_kind!r}")
        if not (self.clamp > 0 and self.prior_clamp >= 0):
            raise ValueError(f"FixedGlowConfig: clamp must be > 0 and prior_clamp >= 0, got {self.clamp}, {self.prior_clamp}")
        if self.pose_dim < 2:
            raise ValueError("FixedGlowConfig: pose_dim must be >= 2")

    @property
    def frame_multiple(self) -> int:
        return 2 ** (self.num_levels - 1)

    def level_dims(self) -> list[tuple[int, int, int]]:
        """``(channels, control channels, factored-out channels)`` of each block."""
        out, d, c = [], self.pose_dim, self.control_dim
        for level in range(self.num_levels):
            split = d // 2 if level < self.num_levels - 1 else 0
            out.append((d, c, split))
            d, c = 2 * (d - split), 2 * c
        return out

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS = {
    "paper": FixedGlowConfig(),
    "small": FixedGlowConfig(num_levels=4, flow_steps=4, hidden=128),
    "cpu": FixedGlowConfig(num_levels=4, flow_steps=4, hidden=128),
    "demo": FixedGlowConfig(num_levels=4, flow_steps=2, hidden=64),
    "tiny": FixedGlowConfig(num_levels=2, flow_steps=2, hidden=16, window=32),
}


def check_window(cfg: FixedGlowConfig, poses, controls) -> tuple[Array, Array]:
    poses, controls = jnp.asarray(poses), jnp.asarray(controls)
    for name, a, d in (("poses", poses, cfg.pose_dim), ("controls", controls, cfg.control_dim)):
        if not jnp.issubdtype(a.dtype, jnp.floating):
            raise ValueError(f"FixedGlow: {name} must be floating point, got dtype {a.dtype}")
        if a.ndim != 3 or a.shape[-1] != d:
            raise ValueError(f"FixedGlow: {name} must have shape (batch, frames, {d}), got {a.shape}")
    if poses.shape[:2] != controls.shape[:2]:
        raise ValueError(f"FixedGlow: poses {poses.shape} and controls {controls.shape} must share (batch, frames)")
    t = poses.shape[1]
    if t % cfg.frame_multiple:
        raise ValueError(
            f"FixedGlow: the window length {t} must be a multiple of 2^(num_levels-1) = {cfg.frame_multiple} "
            f"(num_levels={cfg.num_levels})"
        )
    return poses, controls


# ------------------------------------------------------------------------------------------- model

def flow(cfg: FixedGlowConfig) -> MultiScale:
    """The model as :mod:`moglow_jax.flows` parts: per level, ``K`` Glow steps (:func:`moglow_jax.flows.glow`:
    ActNorm, LULinear and an AffineCoupling with a :class:`WindowConv` conditioner) scanned over the steps, and a
    learned prior (:mod:`moglow_jax.flows.multiscale`)."""
    levels = []
    for d, cd, split in cfg.level_dims():
        coupling = AffineCoupling(d, WindowConv(cfg.hidden), cd, cfg.scale_kind, cfg.clamp)
        steps = glow(d, cfg.flow_steps, coupling=coupling)
        prior = LearnedPrior(split, d - split + cd, cfg.prior_clamp) if split else LearnedPrior(d, cd, cfg.prior_clamp)
        levels.append(Level(steps, prior, split))
    return MultiScale(tuple(levels))


def init(cfg: FixedGlowConfig, key: Array, poses, controls, dtype=jnp.float32):
    """Parameters; every actnorm initialised from this batch (data-dependent, in the normalising order)."""
    x, c = check_window(cfg, poses, controls)
    return flow(cfg).init(key, x.astype(dtype), c.astype(dtype))


def upgrade_params(params):
    """Parameters saved before the model was composed from :mod:`moglow_jax.flows` (each level's steps holding
    ``actnorm``, ``linear`` and ``net``) in the current layout (``net`` becomes ``coupling.conditioner``); current
    parameters are returned unchanged."""
    def level(p):
        steps = p["steps"]
        if isinstance(steps, dict) and set(steps) == {"actnorm", "linear", "net"}:
            steps = {"actnorm": steps["actnorm"], "linear": steps["linear"], "coupling": {"conditioner": steps["net"]}}
        return {**p, "steps": steps}

    return [level(p) for p in params] if isinstance(params, (list, tuple)) else params


def encode(cfg: FixedGlowConfig, params, poses, controls) -> tuple[list[Array], Array]:
    """Standardised latents (one array per factored-out part, then the top) and ``log_det`` ``(batch,)``."""
    x, c = check_window(cfg, poses, controls)
    return flow(cfg).inverse(params, x, c)


def decode(cfg: FixedGlowConfig, params, eps: list[Array], controls) -> Array:
    """The inverse of :func:`encode`: poses ``(batch, T, D)`` from standardised latents."""
    return flow(cfg).forward(params, eps, jnp.asarray(controls))


def log_likelihood(cfg: FixedGlowConfig, params, poses, controls) -> Array:
    """``log p(x | c)`` of each window in nats, ``(batch,)``."""
    eps, log_det = encode(cfg, params, poses, controls)
    return sum(jnp.sum(standard_normal_log_prob(e), axis=-1) for e in eps) + log_det


def nll(cfg: FixedGlowConfig, params, poses, controls) -> Array:
    """Mean negative log-likelihood in nats per dimension (per frame and pose channel)."""
    t = jnp.shape(poses)[1]
    return -jnp.mean(log_likelihood(cfg, params, poses, controls)) / (t * cfg.pose_dim)


def latent_shapes(cfg: FixedGlowConfig, batch: int, frames: int) -> list[tuple[int, ...]]:
    out, t = [], frames
    for d, _, split in cfg.level_dims():
        out.append((batch, t, split if split else d))
        t //= 2
    return out


def sample(cfg: FixedGlowConfig, params, key, controls, temperature: float = 1.0) -> Array:
    """A whole window ``(batch, T, D)`` given its controls ``(batch, T, C)``; temperature scales every prior's
    standard deviation (0 gives each prior's mean exactly)."""
    if isinstance(temperature, (int, float)) and not (math.isfinite(temperature) and temperature >= 0):
        raise ValueError(f"FixedGlow: temperature must be a finite number >= 0, got {temperature}")
    controls = jnp.asarray(controls)
    b, t = controls.shape[:2]
    check_window(cfg, jnp.zeros((b, t, cfg.pose_dim), controls.dtype), controls)
    keys = jax.random.split(key, cfg.num_levels)
    eps = [temperature * jax.random.normal(k, s, controls.dtype) for k, s in zip(keys, latent_shapes(cfg, b, t))]
    return decode(cfg, params, eps, controls)


# One compiled sampler per configuration and shape (a fresh jit per call would retrace and recompile every call).
_sample_compiled = jax.jit(sample, static_argnums=0)


def sample_long(cfg: FixedGlowConfig, params, key, controls, temperature: float = 1.0, overlap: int = 8) -> Array:
    """Motion of any length from consecutive windows ``(batch, F, D)``.

    Windows of ``cfg.window`` frames start every ``window - overlap`` frames, each sampled independently
    from its own controls; over the ``overlap`` frames where two windows meet the poses are cross-faded
    linearly. The model never sees the previous window, so the gait phase may jump at a seam: the
    cross-fade hides the pose discontinuity but can blur a step there (see the locomotion experiment).
    """
    controls = jnp.asarray(controls)
    b, f, _ = controls.shape
    w = cfg.window
    hop = w - overlap
    if not 0 <= overlap < w:
        raise ValueError(f"overlap must be in [0, window={w}), got {overlap}")
    n = max(1, math.ceil((f - overlap) / hop))
    padded = jnp.concatenate([controls, jnp.repeat(controls[:, -1:], n * hop + overlap - f, axis=1)], axis=1)
    starts = [i * hop for i in range(n)]
    windows = jnp.stack([padded[:, s : s + w] for s in starts], axis=1).reshape(b * n, w, -1)
    if not (math.isfinite(temperature) and temperature >= 0):
        raise ValueError(f"FixedGlow: temperature must be a finite number >= 0, got {temperature}")
    poses = _sample_compiled(cfg, params, key, windows, jnp.asarray(temperature, windows.dtype)).reshape(b, n, w, -1)
    out = jnp.zeros((b, n * hop + overlap, cfg.pose_dim), poses.dtype)
    weight = jnp.zeros((n * hop + overlap,), poses.dtype)
    ramp = jnp.ones(w, poses.dtype)
    if overlap:
        fade = (jnp.arange(overlap, dtype=poses.dtype) + 1) / (overlap + 1)
        ramp = ramp.at[:overlap].set(fade).at[w - overlap :].set(fade[::-1])
    for i, s in enumerate(starts):
        r = ramp
        if i == 0 and overlap:
            r = r.at[:overlap].set(1.0)
        if i == n - 1 and overlap:
            r = r.at[w - overlap :].set(1.0)
        out = out.at[:, s : s + w].add(poses[:, i] * r[None, :, None])
        weight = weight.at[s : s + w].add(r)
    return (out / weight[None, :, None])[:, :f]
