"""The paper's baselines, with MoGlow's inputs (past poses with data dropout, control window) and
recurrence (a 2-layer LSTM), but a simple output:

* ``lstm_mse``: deterministic, regresses the next pose by mean squared error (the mean-collapse baseline);
* ``lstm_gauss``: a diagonal Gaussian ``N(mu_t, diag(sigma_t^2))``, whose NLL compares directly with MoGlow's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
from jax import lax

from ..flows.sequence_conditioners import LSTM
from . import windows


@dataclass(frozen=True)
class BaselineConfig:
    pose_dim: int = 63
    control_dim: int = 3
    tau: int = 10
    lookahead: int = 0
    hidden: int = 512
    num_layers: int = 2
    dropout: float = 0.7
    history_dropout: float = 0.0  # as MoGlowConfig.history_dropout
    output: str = "gauss"  # gauss or mse
    global_dim: int = 0
    network: str = "lstm"
    two_biases: bool = True

    def __post_init__(self):
        windows.check_dropout("BaselineConfig", self)

    @property
    def cond_dim(self) -> int:
        return windows.cond_dim(self)

    def to_dict(self) -> dict:
        return asdict(self)


def network(cfg: BaselineConfig) -> LSTM:
    """The LSTM, with a zero-initialised output layer, that maps ``cond_t`` to the output of frame ``t``."""
    return LSTM(cfg.hidden, cfg.num_layers, cfg.two_biases)


def init(cfg: BaselineConfig, key, poses=None, controls=None, dtype=jnp.float32):
    k1, _ = jax.random.split(key)
    return network(cfg).init(k1, cfg.cond_dim, 0, cfg.pose_dim * (2 if cfg.output == "gauss" else 1), dtype)


def loss(cfg: BaselineConfig, params, poses, controls, global_cond=None, pose_keep=None):
    """Training objective: MSE per dimension (``mse``) or Gaussian NLL in nats per dimension (``gauss``)."""
    poses, controls, g = windows.check_window(cfg, poses, controls, global_cond, model=_NAME)
    x, cond = windows.training_conditioning(cfg, poses, controls, g, pose_keep)
    out = network(cfg).run_sequence(params, cond)
    if cfg.output == "mse":
        return jnp.mean((out - x) ** 2)
    mu, log_sigma = out[..., 0::2], out[..., 1::2]
    return jnp.mean(0.5 * ((x - mu) * jnp.exp(-log_sigma)) ** 2 + log_sigma + 0.5 * math.log(2 * math.pi))


def sample(cfg: BaselineConfig, params, key, controls, initial_poses, temperature=1.0, num_frames=None, global_cond=None):
    """Autoregressive rollout (one ``lax.scan``); ``mse`` ignores the key and temperature."""
    num_frames = num_frames or controls.shape[1] - cfg.tau - cfg.lookahead
    history, future = windows.rollout_inputs(cfg, controls, initial_poses, num_frames, global_cond, model=_NAME)
    lstm = network(cfg)

    def body(carry, xs):
        history, state = carry
        control, k = xs
        cond, ctrl = windows.frame_cond(history, control)
        out, state = lstm.step(params, state, cond)
        if cfg.output == "mse":
            pose = out
        else:
            pose = out[..., 0::2] + temperature * jnp.exp(out[..., 1::2]) * jax.random.normal(k, out[..., 0::2].shape)
        return (windows.advance(history, pose, ctrl), state), pose

    state = lstm.zero_state(history.poses.shape[:1], history.poses.dtype)
    _, poses = lax.scan(body, (history, state), (future, jax.random.split(key, num_frames)))
    return jnp.swapaxes(poses, 0, 1)


_NAME = "LSTM baseline"

PRESETS = {
    "paper": BaselineConfig(),
    "small": BaselineConfig(hidden=256),
    "cpu": BaselineConfig(hidden=256),
    "demo": BaselineConfig(hidden=64),
    "tiny": BaselineConfig(hidden=32, dropout=0.5),
}
