"""Sequence conditioners: networks for a coupling that read a sequence and may carry state over time.

The interface (what :class:`~moglow_jax.flows.coupling.AffineCoupling` calls when its conditioner is one of these;
any object with these methods works):

* ``init(key, in_dim, context_dim, out_dim, dtype) -> params``;
* ``run_sequence(params, inputs, context) -> outputs``: ``inputs`` ``batch + (T, in_dim)`` (the coupling's
  pass-through half), ``context`` ``batch + (T, context_dim)`` or None, ``outputs`` ``batch + (T, out_dim)``;
  output ``t`` may depend on inputs and context at frames ``<= t`` only (causal), with the state at zero before
  frame 0. With ``time_major=True`` the layout is ``(T,) + batch + (.)``.
* ``zero_state(batch_shape, dtype) -> state`` and ``step(params, state, inputs_t, context_t) -> (outputs_t, state)``
  for one frame; stepping from ``zero_state`` over the frames gives ``run_sequence``'s outputs.

The networks of :mod:`.recurrent` and :mod:`.temporal_conv` (PyTorch's conventions, so reference weights load one
to one) followed by a zero-initialised linear output layer, so that a fresh coupling is a fixed per-channel scale.
Parameters: ``{"net": [per layer], "out": {"w": (hidden, out_dim), "b": (out_dim,)}}``.

``context_is_data`` (LSTM with ``fused_backward``): the context takes no gradient (controls and past poses are
data); reverse mode then forms only the weight gradient of its projection, never ``g @ w^T``. Leave it False to
differentiate with respect to the context.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp

from . import recurrent
from .base import Array, Params
from .multiscale import temporal_features


@dataclass(frozen=True)
class RecurrentNetwork:
    """Base of the built-in sequence conditioners; ``kind`` picks the network of :mod:`.recurrent`."""

    hidden: int
    layers: int = 2
    two_biases: bool = True
    #: LSTM only: reverse-mode derivatives from the hand-written backward pass (the same derivatives as autodiff
    #: to float rounding; a test pins it). It has no forward-mode rule: set False for ``jax.jvp`` / ``jax.jacfwd``.
    fused_backward: bool = True
    time_major: bool = False
    context_is_data: bool = False

    kind: ClassVar[str] = "lstm"

    def __post_init__(self):
        if self.hidden < 1 or self.layers < 1:
            raise ValueError(f"{type(self).__name__}: hidden and layers must be >= 1, got {self.hidden}, {self.layers}")

    @property
    def _fused(self) -> bool:
        return self.kind == "lstm" and self.fused_backward

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        net = recurrent.init_network(key, self.kind, in_dim + context_dim, self.hidden, self.layers, self.two_biases,
                                     dtype)
        return {"net": net, "out": {"w": jnp.zeros((self.hidden, out_dim), dtype), "b": jnp.zeros((out_dim,), dtype)}}

    def first_projection(self, net, inputs: Array, context: Array | None) -> Array:
        """Layer 0's input projection ``concat(inputs, context) @ w_ih + b_ih``, without the concatenation.

        With ``fused_backward`` the products take :func:`recurrent.project`'s reverse-mode rule, and with
        ``context_is_data`` the context's takes :func:`recurrent.project_data`'s (weight gradient only)."""
        w, d = net[0]["w_ih"], inputs.shape[-1]
        if not self._fused:
            out = inputs @ w[:d] + net[0]["b_ih"]
            return out if context is None else out + context @ w[d:]
        out = recurrent.project(inputs, w[:d]) + net[0]["b_ih"]
        if context is None:
            return out
        return out + (recurrent.project_data if self.context_is_data else recurrent.project)(context, w[d:])

    def run_sequence(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        gx = self.first_projection(params["net"], inputs, context)
        # The networks take one batch axis: fold any others into it (a reshape, no copy).
        if self.time_major:
            flat = gx.reshape(gx.shape[:1] + (-1, gx.shape[-1]))
        else:
            flat = gx.reshape((-1,) + gx.shape[-2:])
        top = recurrent.run_sequence(self.kind, params["net"], flat, fused_backward=self.fused_backward,
                                     time_major=self.time_major)
        return self._output(params, top, gx.shape[:-1])

    def zero_state(self, batch_shape: tuple[int, ...], dtype=jnp.float32):
        """``(h, c)``, each ``(layers, prod(batch_shape), hidden)`` (see :func:`recurrent.zero_state`)."""
        return recurrent.zero_state(self.kind, self.layers, math.prod(batch_shape), self.hidden, dtype)

    def step(self, params: Params, state, inputs: Array, context: Array | None = None):
        gx = self.first_projection(params["net"], inputs, context)
        top, state = recurrent.run_step(self.kind, params["net"], gx.reshape(-1, gx.shape[-1]), state)
        return self._output(params, top, gx.shape[:-1]), state

    @staticmethod
    def _output(params: Params, top: Array, lead: tuple[int, ...]) -> Array:
        """The zero-initialised output layer on the top layer's activations, unfolded to the ``lead`` axes."""
        out = top @ params["out"]["w"] + params["out"]["b"]
        return out.reshape(lead + out.shape[-1:])


@dataclass(frozen=True)
class LSTM(RecurrentNetwork):
    """A multi-layer LSTM (PyTorch's gates ``i, f, g, o``; ``two_biases`` keeps ``b_ih`` and ``b_hh``)."""

    kind: ClassVar[str] = "lstm"


@dataclass(frozen=True)
class GRU(RecurrentNetwork):
    """A multi-layer GRU (PyTorch's gates ``r, z, n``; always two biases)."""

    kind: ClassVar[str] = "gru"


@dataclass(frozen=True)
class FeedForward(RecurrentNetwork):
    """Two ReLU layers of ``hidden`` units per frame, no state over time (``layers`` is not used)."""

    kind: ClassVar[str] = "ff"


@dataclass(frozen=True)
class TemporalConv(RecurrentNetwork):
    """A causal dilated temporal convolution of ``layers`` blocks (receptive field ``2^layers`` frames;
    :mod:`.temporal_conv`); its state is each block's past activations."""

    kind: ClassVar[str] = "tcn"


@dataclass(frozen=True)
class GatedTemporalConv(RecurrentNetwork):
    """:class:`TemporalConv` with WaveNet's gate, which keeps every activation bounded."""

    kind: ClassVar[str] = "gtcn"


NETWORKS: dict[str, type[RecurrentNetwork]] = {
    cls.kind: cls for cls in (LSTM, GRU, FeedForward, TemporalConv, GatedTemporalConv)}


def network(kind: str, hidden: int, layers: int = 2, **options) -> RecurrentNetwork:
    """The built-in conditioner of that ``kind`` (``lstm``, ``gru``, ``ff``, ``tcn``, ``gtcn``)."""
    if kind not in NETWORKS:
        raise ValueError(f"unknown sequence conditioner {kind!r}; choose from {sorted(NETWORKS)}")
    return NETWORKS[kind](hidden, layers, **options)


def is_sequence_conditioner(conditioner) -> bool:
    """True for a conditioner with the interface above (a Flax module is a per-frame conditioner)."""
    return all(hasattr(conditioner, name) for name in ("run_sequence", "zero_state", "step"))


@dataclass(frozen=True)
class WindowConv:
    """A whole-window (non-causal) conditioner, the fixed-length model's: ``concat(inputs, context)`` through a
    width-3 convolution over time (frames ``t-1, t, t+1``, zeros beyond the ends), ReLU, a width-1 layer, ReLU, and
    a zero-initialised width-1 output layer. Sequences ``batch + (T, .)``. Output ``t`` sees frame ``t + 1``, so
    there is no one-frame pass: a coupling with it has ``forward`` and ``inverse`` over whole windows only.
    Parameters ``{"w1", "b1", "w2", "b2", "w3", "b3"}`` (Glorot-normal hidden weights, zero biases)."""

    hidden: int

    def init(self, key: Array, in_dim: int, context_dim: int, out_dim: int, dtype=jnp.float32) -> Params:
        k1, k2 = jax.random.split(key)
        glorot = lambda k, shape: jax.random.normal(k, shape, dtype) * jnp.sqrt(2.0 / (shape[0] + shape[1]))
        return {
            "w1": glorot(k1, (3 * (in_dim + context_dim), self.hidden)), "b1": jnp.zeros((self.hidden,), dtype),
            "w2": glorot(k2, (self.hidden, self.hidden)), "b2": jnp.zeros((self.hidden,), dtype),
            "w3": jnp.zeros((self.hidden, out_dim), dtype), "b3": jnp.zeros((out_dim,), dtype),
        }

    def run_sequence(self, params: Params, inputs: Array, context: Array | None = None) -> Array:
        u = inputs if context is None else jnp.concatenate([inputs, context], axis=-1)
        h = jax.nn.relu(temporal_features(u) @ params["w1"] + params["b1"])
        h = jax.nn.relu(h @ params["w2"] + params["b2"])
        return h @ params["w3"] + params["b3"]

    def zero_state(self, batch_shape, dtype=jnp.float32):
        raise ValueError("WindowConv: a whole-window conditioner (each frame sees the next one) has no one-frame pass")

    def step(self, params: Params, state, inputs: Array, context: Array | None = None):
        self.zero_state(())
