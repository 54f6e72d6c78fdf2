"""MoGlow's static configuration (:class:`MoGlowConfig`), its presets and its rollout state (:class:`StreamState`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal, NamedTuple

import jax

from ..flows import distributions, sequence_conditioners, transformers
from . import windows
from .bone_carry import BoneCarry
from .foot_carry import FootCarry

Array = jax.Array


@dataclass(frozen=True)
class MoGlowConfig:
    """Static configuration of a MoGlow model (hashable; the parameters live in a pytree)."""

    pose_dim: int = 63
    control_dim: int = 3
    tau: int = 10
    lookahead: int = 0
    flow_steps: int = 16
    hidden: int = 512
    num_layers: int = 2
    dropout: float = 0.7
    #: The probability that a training window loses its whole pose history (:func:`windows.dropout_mask`).
    history_dropout: float = 0.0
    #: Training only: Gaussian noise of this standard deviation (normalised units) added to every control the model
    #: reads, so that it does not lean on the capture's exact control (a drawn path's is never that exact).
    control_noise: float = 0.0
    #: The couplings' conditioner, by name (:data:`moglow_jax.flows.sequence_conditioners.NETWORKS`).
    network: Literal["lstm", "gru", "ff", "tcn", "gtcn"] = "lstm"
    two_biases: bool = True
    scale_kind: Literal["sigmoid", "exp", "additive"] = "sigmoid"
    #: The couplings' elementwise transformer: "affine" (``scale_kind``) or "spline", a rational-quadratic spline
    #: of ``spline_bins`` bins on [-spline_bound, spline_bound] (normalised units), the identity outside.
    transformer: Literal["affine", "spline"] = "affine"
    spline_bins: int = 8
    spline_bound: float = 4.0
    #: The latent distribution: "normal" (standard normal) or "student_t" (multivariate, ``base_df`` degrees of
    #: freedom; :class:`moglow_jax.flows.StudentT`).
    base: Literal["normal", "student_t"] = "normal"
    base_df: float | None = None
    global_dim: int = 0
    #: LSTM only: reverse-mode derivatives from the hand-written backward pass
    #: (:func:`moglow_jax.flows.sequence_conditioners.lstm.lstm_layer`); the same derivatives as autodiff to float
    #: rounding. It has no forward-mode rule: set False for ``jax.jvp`` / ``jax.jacfwd`` of the likelihood.
    fused_backward: bool = True
    #: Each foot joint in contact is drawn toward where it stood in the world in the previous frame
    #: (:mod:`moglow_jax.models.foot_carry`); None: no carry. Fitted to the training data by training
    #: (``foot_carry=true``) and saved with the run.
    carry: FootCarry | None = None
    #: The elbows', hands' and knees' distances from their parents drawn toward the bones' lengths
    #: (:mod:`moglow_jax.models.bone_carry`); None: none. Fitted by training (``bone_carry=true``), saved with the run.
    bone_carry: BoneCarry | None = None

    def __post_init__(self):
        if isinstance(self.carry, dict):  # from config.json
            object.__setattr__(self, "carry", FootCarry(**self.carry))
        if isinstance(self.bone_carry, dict):
            object.__setattr__(self, "bone_carry", BoneCarry(**self.bone_carry))
        if self.carry is not None and self.tau < 1:
            raise ValueError("MoGlowConfig: a foot carry reads the previous pose, so it needs tau >= 1")
        for name in ("pose_dim", "control_dim", "flow_steps", "hidden", "num_layers"):
            if getattr(self, name) < 1:
                raise ValueError(f"MoGlowConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.tau < 0 or self.lookahead < 0 or self.global_dim < 0:
            raise ValueError("MoGlowConfig: tau, lookahead and global_dim must be >= 0")
        windows.check_dropout("MoGlowConfig", self)
        if self.network not in sequence_conditioners.NETWORKS:
            raise ValueError(f"MoGlowConfig.network must be one of {sorted(sequence_conditioners.NETWORKS)}, "
                             f"got {self.network!r}")
        if self.scale_kind not in ("sigmoid", "exp", "additive"):
            raise ValueError(f"MoGlowConfig.scale_kind must be 'sigmoid', 'exp' or 'additive', got {self.scale_kind!r}")
        if self.transformer not in ("affine", "spline"):
            raise ValueError(f"MoGlowConfig.transformer must be 'affine' or 'spline', got {self.transformer!r}")
        self.coupling_transformer  # noqa: B018  (checks the spline's settings)
        self.base_distribution  # noqa: B018  (checks base and base_df)
        if self.pose_dim < 2:
            raise ValueError(f"MoGlowConfig.pose_dim must be >= 2 (a coupling passes half of it through), got {self.pose_dim}")

    @property
    def split(self) -> int:
        return self.pose_dim // 2

    @property
    def cond_dim(self) -> int:
        return windows.cond_dim(self)

    @property
    def coupling_transformer(self):
        """The couplings' transformer object (:mod:`moglow_jax.flows.transformers`)."""
        if self.transformer == "spline":
            return transformers.RationalQuadraticSpline(self.spline_bins, self.spline_bound)
        return transformers.Affine(self.scale_kind)

    @property
    def base_distribution(self):
        """The latent distribution object (:mod:`moglow_jax.flows.distributions`)."""
        try:
            return distributions.base_distribution(self.base, self.base_df)
        except ValueError as e:
            raise ValueError(f"MoGlowConfig: {e}") from None

    @property
    def out_dim(self) -> int:
        return self.coupling_transformer.num_params(self.pose_dim - self.split)

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, MoGlowConfig] = {
    "paper": MoGlowConfig(),
    "small": MoGlowConfig(flow_steps=8, hidden=128, dropout=0.7),
    # From the settings study on the validation split (experiments/locomotion/HISTORY.md): the gated temporal
    # convolution (64-frame receptive field) without data dropout reached the best validation NLL and motion
    # metrics per CPU-hour, and its bounded activations keep long rollouts finite.
    "cpu": MoGlowConfig(flow_steps=8, hidden=128, num_layers=6, network="gtcn", dropout=0.0),
    "demo": MoGlowConfig(flow_steps=4, hidden=64, num_layers=6, network="gtcn", dropout=0.0),
    "tiny": MoGlowConfig(flow_steps=2, hidden=16, dropout=0.5),
}


def preset(name: str, **overrides) -> MoGlowConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown MoGlow preset {name!r}; choose from {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)


class StreamState(NamedTuple):
    """Carry of the autoregressive rollout (a pytree).

    ``conditioner``: the flow's state (:mod:`moglow_jax.flows.sequence`); for the default flow a dict with one
    entry per step member, ``{"actnorm": (), "linear": (), "coupling": s}``, ``s`` the conditioner's own state
    stacked over the K steps (LSTM: ``(h, c)``, each ``(K, layers, batch, hidden)``; GRU: ``h``; convolutions: each
    step's past activations, ``(K, 2^layers - 1, batch, hidden)``; feed-forward: ``()``); ``poses``: the last ``tau`` poses,
    ``(batch, tau, D)``; ``controls``: the last ``tau + lambda`` controls, ``(batch, tau + lambda, C)``;
    ``global_cond``: ``(batch, G)``.
    """

    conditioner: Any
    poses: Array
    controls: Array
    global_cond: Array

    @property
    def history(self) -> windows.History:
        return windows.History(self.poses, self.controls, self.global_cond)
