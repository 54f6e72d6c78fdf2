"""Glow: steps of actnorm, LU linear and affine coupling, and a flow of K such steps."""

from __future__ import annotations

from collections.abc import Sequence

from .actnorm import ActNorm
from .compose import Chain, Stack
from .coupling import AffineCoupling, ScaleKind
from .linear import LULinear


def glow_step(
    dim: int,
    context_dim: int = 0,
    hidden: Sequence[int] = (64, 64),
    scale_kind: ScaleKind = "sigmoid",
) -> Chain:
    """One Glow step, ``Chain([ActNorm, LULinear, AffineCoupling])`` (normalising order)."""
    return Chain(
        [ActNorm(dim), LULinear(dim), AffineCoupling.with_mlp(dim, context_dim, hidden, scale_kind=scale_kind)]
    )


def glow(
    dim: int,
    num_steps: int,
    context_dim: int = 0,
    hidden: Sequence[int] = (64, 64),
    scale_kind: ScaleKind = "sigmoid",
    unroll: bool = False,
) -> Stack:
    """A Glow flow of ``num_steps`` steps with stacked parameters, run under ``lax.scan``."""
    return Stack(glow_step(dim, context_dim, hidden, scale_kind), num_steps, unroll=unroll)
