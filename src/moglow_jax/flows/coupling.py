"""Couplings (RealNVP/Glow/Neural Spline Flows): any elementwise transformer (:mod:`.transformers`) of half the
channels, its parameters from a pluggable conditioner (a per-frame Flax network or a sequence conditioner)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from . import sequence
from .base import Array, Params, check_context, check_input, check_params, check_params_alone
from .sequence_conditioners import is_sequence_conditioner
from .transformers import Affine, ScaleKind, Transformer, coupling_scale  # noqa: F401  (coupling_scale re-exported)


class _Coupling:
    """What every coupling shares: ``dim``, ``conditioner``, ``context_dim`` and a :attr:`transformer`."""

    dim: int
    conditioner: Any
    context_dim: int

    def _check_fields(self, name: str) -> None:
        if not isinstance(self.dim, int) or self.dim < 2:
            raise ValueError(f"{name}: dim must be an integer >= 2 (it passes dim // 2 channels through and "
                             f"transforms the rest), got {self.dim!r}")
        if self.context_dim < 0:
            raise ValueError(f"{name}: context_dim must be >= 0, got {self.context_dim}")

    @property
    def split(self) -> int:
        return self.dim // 2

    @property
    def conditioner_out_dim(self) -> int:
        """Raw outputs the conditioner gives per example: what the transformer needs for ``dim - dim // 2`` channels."""
        return self.transformer.num_params(self.dim - self.split)

    @property
    def sequential(self) -> bool:
        """True when the conditioner is a sequence conditioner (it reads the whole sequence, or carries a state)."""
        return is_sequence_conditioner(self.conditioner)

    @property
    def _whole_window(self) -> bool:
        """A window conditioner (``whole_window``, :class:`~.window_conv.WindowConv`): whole windows only."""
        return getattr(self.conditioner, "whole_window", False)

    def _check(self, where: str, x: Array, context) -> tuple[Array, Array | None]:
        x = check_input(f"{type(self).__name__}.{where}", x, self.dim)
        context = check_context(f"{type(self).__name__}.{where}", context, self.context_dim, x.shape[:-1])
        return x, context

    def _checked(self, h: Array, x_a: Array) -> Array:
        expected = x_a.shape[:-1] + (self.conditioner_out_dim,)
        if h.shape != expected:
            raise ValueError(
                f"{type(self).__name__}: conditioner must return shape {expected} "
                f"(batch + (conditioner_out_dim={self.conditioner_out_dim},)), got {h.shape}"
            )
        return h

    def _conditioner_output(self, params: Params, x_a: Array, context: Array | None) -> Array:
        if self.sequential:
            return self._checked(self.conditioner.run_sequence(params["conditioner"], x_a, context), x_a)
        return self._checked(self.conditioner.apply(params["conditioner"], x_a, context), x_a)

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        x, context = self._check("init", x, context)
        if self.sequential or self._whole_window:
            return {"conditioner": self.conditioner.init(key, self.split, self.context_dim, self.conditioner_out_dim,
                                                         x.dtype)}
        variables = self.conditioner.init(key, x[..., : self.split], context)
        # Flax initialises float32 whatever the data; the parameters follow the data's dtype instead.
        return {"conditioner": jax.tree_util.tree_map(lambda a: a.astype(x.dtype), variables)}

    def _couple(self, where: str, x: Array, context, output, generate: bool, params: Params):
        """``x_b`` mapped given ``h, extra = output(x_a, context)``; returns ``(y, log_det, extra)``."""
        x, context = self._check(where, x, context)
        if not isinstance(params, sequence.Prepared):
            check_params(f"{type(self).__name__}.{where}", self, params, x)
        x_a, x_b = x[..., : self.split], x[..., self.split :]
        h, extra = output(x_a, context)
        y_b, log_det = (self.transformer.generate if generate else self.transformer.normalise)(x_b, h)
        return jnp.concatenate([x_a, y_b], axis=-1), log_det, extra

    def _whole(self, where: str, params: Params):
        sequence.check_not_prepared(f"{type(self).__name__}.{where}", params)
        return lambda x_a, context: (self._conditioner_output(params, x_a, context), None)

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        return self._couple("inverse", x, context, self._whole("inverse", params), False, params)[:2]

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        return self._couple("forward", z, context, self._whole("forward", params), True, params)[:2]

    # One-frame passes (the sequence contract, :mod:`.sequence`).

    def init_state(self, params: Params, batch_shape: tuple[int, ...], dtype=jnp.float32):
        return self.conditioner.zero_state(tuple(batch_shape), dtype) if self.sequential else ()

    def prepare(self, params: Params) -> sequence.Prepared:
        """The conditioner's parameters laid out for the one-frame passes (its ``prepare``, when it has one)."""
        check_params_alone(f"{type(self).__name__}.prepare", self, params)
        inner = params["conditioner"]
        if self.sequential and hasattr(self.conditioner, "prepare"):
            inner = self.conditioner.prepare(inner, self.split)
        return sequence.Prepared({"conditioner": inner})

    def precompute(self, prepared: sequence.Prepared, state, context: Array | None = None):
        """The conditioner's ``precompute`` (what its step computes before it sees the frame), or None."""
        if not (self.sequential and hasattr(self.conditioner, "precompute")):
            return None
        return self.conditioner.precompute(prepared.layout["conditioner"], state, context)

    def _one_frame(self, where: str, params: Params, state, precomputed):
        if self._whole_window:
            raise ValueError(f"{type(self).__name__}.{where}: its conditioner {type(self.conditioner).__name__} reads "
                             f"whole windows (each frame sees the next one), so it has no one-frame pass")
        inner = params.layout if isinstance(params, sequence.Prepared) else params

        def output(x_a, context):
            if not self.sequential:
                return self._conditioner_output(inner, x_a, context), state
            extra = () if precomputed is None else (precomputed,)
            h, new_state = self.conditioner.step(inner["conditioner"], state, x_a, context, *extra)
            return self._checked(h, x_a), new_state
        return output

    def inverse_step(self, params: Params, state, x: Array, context: Array | None = None, precomputed=None):
        output = self._one_frame("inverse_step", params, state, precomputed)
        return self._couple("inverse_step", x, context, output, False, params)

    def forward_step(self, params: Params, state, z: Array, context: Array | None = None, precomputed=None):
        output = self._one_frame("forward_step", params, state, precomputed)
        return self._couple("forward_step", z, context, output, True, params)


def _mlp(out_dim: int, hidden: Sequence[int]):
    from .conditioners import MLP  # Flax is imported only by the couplings that use a Flax network

    return MLP(out_dim=out_dim, hidden=tuple(hidden))


@dataclass(frozen=True)
class Coupling(_Coupling):
    """Coupling layer with any elementwise transformer (distrax's ``SplitCoupling``, flowjax's ``Coupling``).

    The first ``dim // 2`` channels ``x_a`` pass through unchanged; ``h = conditioner(x_a, context)`` parameterises
    ``transformer`` (:mod:`.transformers`: :class:`~.transformers.Affine`,
    :class:`~.transformers.RationalQuadraticSpline`, :class:`~.transformers.DistraxTransformer`, or your own) for
    the other ``dim - dim // 2`` channels ``x_b``.

    Normalising: ``z_b = g(x_b; h)``, ``log_det = sum log g'(x_b; h)``. Generative: ``x_b = g^{-1}(z_b; h)``,
    ``log_det`` its negative at the same point. The conditioner's output size is :attr:`conditioner_out_dim`
    (``transformer.num_params(dim - dim // 2)``); it is a per-frame Flax network or a sequence conditioner, as for
    :class:`AffineCoupling`.
    """

    dim: int
    conditioner: Any
    transformer: Transformer
    context_dim: int = 0

    def __post_init__(self):
        self._check_fields("Coupling")
        if not isinstance(self.transformer, Transformer):
            raise ValueError(f"Coupling: transformer must have num_params, normalise and generate "
                             f"(flows.transformers), got {type(self.transformer).__name__}")

    @classmethod
    def with_mlp(cls, dim: int, transformer: Transformer, context_dim: int = 0,
                 hidden: Sequence[int] = (64, 64)) -> Coupling:
        """A coupling with an :class:`MLP` conditioner of the right output size."""
        return cls(dim, _mlp(transformer.num_params(dim - dim // 2), hidden), transformer, context_dim)


@dataclass(frozen=True)
class AffineCoupling(_Coupling):
    """Affine coupling layer: :class:`Coupling` with the :class:`~.transformers.Affine` transformer.

    The first ``dim // 2`` channels ``x_a`` pass through unchanged; ``h = conditioner(x_a, context)``
    gives a shift (even channels of ``h``) and a raw scale (odd channels) for the other
    ``dim - dim // 2`` channels ``x_b``.

    Normalising: ``z_b = (x_b + shift) * scale``, ``log_det = sum(log scale)``.
    Generative: ``x_b = z_b / scale - shift``, ``log_det = -sum(log scale)``.

    ``scale`` is chosen by ``scale_kind`` (see :func:`coupling_scale`). The conditioner's output size is
    :attr:`conditioner_out_dim` and a fresh conditioner outputs zeros (a zero-initialised last layer). It is either

    * a per-frame network, a Flax module ``apply(variables, inputs, context)`` such as :class:`MLP`: the layer is
      stateless, and over a sequence each frame is its own batch element; or
    * a sequence conditioner (:mod:`.sequence_conditioners`: LSTM, GRU, temporal convolution, or your own):
      ``forward`` and ``inverse`` then take sequences ``batch + (T, dim)`` with contexts ``batch + (T, context_dim)``
      and the layer carries the conditioner's state for the one-frame passes (:mod:`.sequence`); or
    * a window conditioner (``whole_window``, :class:`~.window_conv.WindowConv`): whole windows, no one-frame pass.
    """

    dim: int
    conditioner: Any
    context_dim: int = 0
    scale_kind: ScaleKind = "sigmoid"
    clamp: float = 2.0

    def __post_init__(self):
        self._check_fields("AffineCoupling")
        if self.scale_kind not in ("sigmoid", "exp", "additive"):
            raise ValueError(f"AffineCoupling: scale_kind must be 'sigmoid', 'exp' or 'additive', got {self.scale_kind!r}")
        if not self.clamp > 0:
            raise ValueError(f"AffineCoupling: clamp must be > 0, got {self.clamp}")

    @property
    def transformer(self) -> Affine:
        return Affine(self.scale_kind, self.clamp)

    @classmethod
    def with_mlp(cls, dim: int, context_dim: int = 0, hidden: Sequence[int] = (64, 64), **kwargs) -> AffineCoupling:
        """A coupling with an :class:`MLP` conditioner of the right output size."""
        out = Affine(kwargs.get("scale_kind", "sigmoid")).num_params(dim - dim // 2)
        return cls(dim, _mlp(out, hidden), context_dim, **kwargs)
