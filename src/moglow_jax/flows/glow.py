"""Glow: steps of actnorm, LU linear and a coupling, and a flow of K such steps."""

from __future__ import annotations

from collections.abc import Sequence

from .actnorm import ActNorm
from .base import Bijector
from .compose import Chain, Stack
from .coupling import AffineCoupling, ScaleKind
from .linear import LULinear

#: The names of a Glow step's members, in the normalising order (the keys of its parameters and state).
STEP_NAMES = ("actnorm", "linear", "coupling")


def glow_step(
    dim: int,
    context_dim: int = 0,
    hidden: Sequence[int] = (64, 64),
    scale_kind: ScaleKind = "sigmoid",
    coupling: Bijector | None = None,
) -> Chain:
    """One Glow step, ``Chain([ActNorm, LULinear, coupling], names=STEP_NAMES)`` (normalising order).

    ``coupling``: None for an :class:`AffineCoupling` with an :class:`MLP` conditioner (``hidden``, ``scale_kind``),
    or any bijector of this ``dim`` (a coupling with a sequence conditioner makes the step a sequence bijector)."""
    if coupling is None:
        coupling = AffineCoupling.with_mlp(dim, context_dim, hidden, scale_kind=scale_kind)
    return Chain([ActNorm(dim), LULinear(dim), coupling], names=STEP_NAMES)


def glow(
    dim: int,
    num_steps: int,
    context_dim: int = 0,
    hidden: Sequence[int] = (64, 64),
    scale_kind: ScaleKind = "sigmoid",
    unroll: bool = False,
    coupling: Bijector | None = None,
) -> Stack:
    """A Glow flow of ``num_steps`` steps with stacked parameters, run under ``lax.scan``."""
    return Stack(glow_step(dim, context_dim, hidden, scale_kind, coupling), num_steps, unroll=unroll)
