"""Pure-function normalising-flow bijectors (see :mod:`moglow_jax.flows.base` for the contract, and
:mod:`moglow_jax.flows.sequence` for bijectors over sequences with a state over time).

The distrax adaptors (``as_distribution``, ``to_distrax``) and the Flax ``MLP`` conditioner are imported on first
use, so that importing the bijectors does not import distrax (and TFP) or Flax.
"""

from . import sequence
from .actnorm import ActNorm
from .base import FROZEN_KEYS, Bijector, log_prob, standard_normal_log_prob, trainable_mask
from .compose import Chain, Invert, Stack
from .coupling import AffineCoupling, Coupling, coupling_scale
from .distributions import StandardNormal, StudentT
from .glow import glow, glow_step
from .linear import FullLinear, LULinear
from .permute import Permute
from .sequence import SequenceBijector
from .sequence_conditioners import GRU, LSTM, FeedForward, GatedTemporalConv, TemporalConv
from .transformers import Affine, DistraxTransformer, RationalQuadraticSpline

_LAZY = {"MLP": "conditioners", "as_distribution": "distrax_interop", "to_distrax": "distrax_interop"}

__all__ = [
    "ActNorm", "Affine", "AffineCoupling", "Bijector", "Chain", "Coupling", "DistraxTransformer", "FROZEN_KEYS",
    "FeedForward", "FullLinear", "GRU", "GatedTemporalConv", "Invert", "LSTM", "LULinear", "MLP", "Permute",
    "RationalQuadraticSpline", "SequenceBijector", "Stack", "StandardNormal", "StudentT", "TemporalConv",
    "as_distribution", "coupling_scale", "glow", "glow_step", "log_prob", "sequence", "standard_normal_log_prob",
    "to_distrax", "trainable_mask",
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
