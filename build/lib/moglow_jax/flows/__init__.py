"""Pure-function normalising-flow bijectors (see :mod:`moglow_jax.flows.base` for the contract)."""

from .actnorm import ActNorm
from .base import FROZEN_KEYS, Bijector, trainable_mask
from .compose import Chain, Invert, Stack
from .conditioners import MLP
from .coupling import AffineCoupling, coupling_scale
from .distrax_interop import as_distribution, log_prob, standard_normal_log_prob, to_distrax
from .glow import glow, glow_step
from .linear import FullLinear, LULinear
from .permute import Permute

__all__ = [
    "ActNorm", "AffineCoupling", "Bijector", "Chain", "FROZEN_KEYS", "FullLinear", "Invert", "LULinear", "MLP",
    "Permute", "Stack", "as_distribution", "coupling_scale", "glow", "glow_step", "log_prob",
    "standard_normal_log_prob", "to_distrax", "trainable_mask",
]
