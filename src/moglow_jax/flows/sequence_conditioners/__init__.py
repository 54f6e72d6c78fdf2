"""Sequence conditioners: networks for a coupling that read a sequence and may carry state over time.

The interface (what :class:`~moglow_jax.flows.Coupling` calls when its conditioner is one of these; any object with
these methods works, and adding one is one new module):

* ``init(key, in_dim, context_dim, out_dim, dtype) -> params``;
* ``run_sequence(params, inputs, context) -> outputs``: ``inputs`` ``batch + (T, in_dim)`` (the coupling's
  pass-through half), ``context`` ``batch + (T, context_dim)`` or None, ``outputs`` ``batch + (T, out_dim)``;
  output ``t`` may depend on inputs and context at frames ``<= t`` only (causal), with the state at zero before
  frame 0. A conditioner with a ``time_major`` field set reads ``(T,) + batch + (.)`` instead.
* ``zero_state(batch_shape, dtype) -> state`` (the conditioner's own pytree) and ``step(params, state, inputs_t,
  context_t) -> (outputs_t, state)`` for one frame; stepping from ``zero_state`` over the frames gives
  ``run_sequence``'s outputs.
* optionally ``prepare(params, in_dim) -> prepared``: the parameters laid out for ``step``, which then accepts
  ``prepared`` in their place (a generation loop prepares once; :func:`moglow_jax.flows.sequence.prepare`).

The built-in ones, each in its own module, follow PyTorch's conventions (so reference weights load one to one) and
end in a zero-initialised linear output layer, so that a fresh coupling is a fixed per-channel map. Their
parameters are ``{"net": [per layer], "out": {"w": (hidden, out_dim), "b": (out_dim,)}}``:

==================== ============== ====================================== ==============================
class                ``network=``   state                                  module
==================== ============== ====================================== ==============================
:class:`LSTM`        ``"lstm"``     ``(h, c)``, each ``(layers, B, H)``    :mod:`.lstm`
:class:`GRU`         ``"gru"``      ``h``, ``(layers, B, H)``              :mod:`.gru`
:class:`FeedForward` ``"ff"``       ``()`` (none)                          :mod:`.feed_forward`
:class:`TemporalConv` ``"tcn"``     past activations ``(2^L - 1, B, H)``   :mod:`.temporal_conv`
:class:`GatedTemporalConv` ``"gtcn"`` as ``tcn``                           :mod:`.temporal_conv`
==================== ============== ====================================== ==============================

``B`` is the product of the batch axes. The fixed-length model's window network, which sees the next frame and so
has no one-frame pass, is not a sequence conditioner: :class:`moglow_jax.flows.window_conv.WindowConv`.
"""

from __future__ import annotations

from dataclasses import fields

from .feed_forward import FeedForward
from .gru import GRU
from .lstm import LSTM
from .temporal_conv import GatedTemporalConv, TemporalConv

__all__ = ["FeedForward", "GRU", "GatedTemporalConv", "LSTM", "NETWORKS", "TemporalConv", "is_sequence_conditioner",
           "network"]

#: The built-in conditioners by the name a configuration gives them (``MoGlowConfig.network``).
NETWORKS = {cls.name: cls for cls in (LSTM, GRU, FeedForward, TemporalConv, GatedTemporalConv)}


def network(name: str, hidden: int, layers: int = 2, **options):
    """The built-in conditioner called ``name`` (:data:`NETWORKS`), given the settings it has: ``layers`` and the
    ``options`` (``two_biases``, ``fused_backward``, ``time_major``, ``context_is_data``) that are fields of its class
    are passed, the others do not apply to it (a feed-forward network has no layers setting, only an LSTM has two
    biases)."""
    if name not in NETWORKS:
        raise ValueError(f"unknown sequence conditioner {name!r}; choose from {sorted(NETWORKS)}")
    cls = NETWORKS[name]
    own = {f.name for f in fields(cls)}
    settings = {k: v for k, v in {"layers": layers, **options}.items() if k in own}
    return cls(hidden, **settings)


def is_sequence_conditioner(conditioner) -> bool:
    """True for a conditioner with the interface above (a Flax module is a per-frame conditioner)."""
    return all(hasattr(conditioner, name) for name in ("run_sequence", "zero_state", "step"))
