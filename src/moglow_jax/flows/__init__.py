"""Pure-function normalising-flow bijectors (see :mod:`moglow_jax.flows.base` for the contract).

The distrax adaptors (``as_distribution``, ``to_distrax``) and the Flax ``MLP`` conditioner are imported on first
use, so that importing the bijectors does not import distrax (and TFP) or Flax.
"""

from .actnorm import ActNorm
from .base import FROZEN_KEYS, Bijector, log_prob, standard_normal_log_prob, trainable_mask
from .compose import Chain, Invert, Stack
from .coupling import AffineCoupling, coupling_scale
from .glow import glow, glow_step
from .linear import FullLinear, LULinear
from .permute import Permute

_LAZY = {"MLP": "conditioners", "as_distribution": "distrax_interop", "to_distrax": "distrax_interop"}

__all__ = [
    "ActNorm", "AffineCoupling", "Bijector", "Chain", "FROZEN_KEYS", "FullLinear", "Invert", "LULinear", "MLP",
    "Permute", "Stack", "as_distribution", "coupling_scale", "glow", "glow_step", "log_prob",
    "standard_normal_log_prob", "to_distrax", "trainable_mask",
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
