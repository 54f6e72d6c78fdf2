"""The sequence contract: bijectors over a sequence of frames whose conditioner may carry state over time.

A *sequence bijector* is a :class:`~moglow_jax.flows.base.Bijector` whose ``forward`` and ``inverse`` take a
whole sequence and return one log-determinant per frame:

* ``x``, ``z``: ``batch_shape + (T, dim)``; ``context``: ``batch_shape + (T, context_dim)``;
  ``log_det``: ``batch_shape + (T,)``, the log-determinant of frame ``t``'s map given everything before it.
  (A conditioner built with ``time_major=True`` reads ``(T,) + batch_shape + (dim,)`` instead, and ``log_det``
  is then ``(T,) + batch_shape``: the layout its recurrence runs in, with no transposes.)
* ``inverse(params, x, context) -> (z, log_det)`` normalises the whole sequence, what training needs; a
  conditioner may compute it in parallel over time (a convolution, or an LSTM whose recurrence is the only loop).
* ``forward(params, z, context) -> (x, log_det)`` is the whole-sequence generative pass.

and which adds the one-frame passes that sampling and streaming need, with an explicit state pytree:

* ``init_state(params, batch_shape, dtype) -> state``: the state before the first frame (``params`` may be None
  for a state that does not depend on the parameters, as for every built-in bijector);
* ``inverse_step(params, state, x_t, context_t) -> (z_t, log_det_t, state)`` and
  ``forward_step(params, state, z_t, context_t) -> (x_t, log_det_t, state)``, with ``x_t``, ``z_t``:
  ``batch_shape + (dim,)``, ``context_t``: ``batch_shape + (context_dim,)``, ``log_det_t``: ``batch_shape``.

Running ``inverse_step`` over ``t = 0 .. T-1`` from ``init_state`` gives ``inverse``'s ``z`` and ``log_det``
(a test pins it for every conditioner). ``forward_step`` inverts ``inverse_step`` at the same state:
``x_t = forward_step(s, inverse_step(s, x_t)[0])[0]``, and both return the same next state, the state after
seeing ``x_t``. The coupling's conditioner reads only the pass-through half, which both directions know,
so the whole-sequence ``forward`` needs no loop over time either.

Generation calls ``forward_step`` once per frame with the same parameters, so a bijector may lay them out for it
once: ``prepare(params) -> Prepared`` (optional). The one-frame passes accept a :class:`Prepared` in place of the
parameters, with the same results to float rounding (a test pins it for every built-in bijector and conditioner);
the whole-sequence passes take the parameters themselves. :class:`Stack` prepares each copy's parameters as their
own arrays (a scan that slices a stacked weight copies it every frame), :class:`LULinear` its inverse matrix, the
built-in sequence conditioners their weights split by input. Use :func:`prepare`, which returns the parameters
unchanged for a bijector without the method.

Stateless bijectors (:class:`ActNorm`, :class:`LULinear`, :class:`Permute`, a coupling with a per-frame
conditioner) satisfy the contract as they are: their ``forward`` and ``inverse`` treat ``T`` as one more batch
axis, and the functions below give them an empty state and one-frame passes that are their ``forward`` and
``inverse``. :class:`Chain` and :class:`Stack` compose sequence bijectors (their states are a tuple, or a
dict for a named chain, and a pytree stacked over the steps). Use the functions of this module, not the
methods, when a bijector may be stateless.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax.numpy as jnp

from .base import Array, Bijector, Params

State = Any


@runtime_checkable
class SequenceBijector(Bijector, Protocol):
    """Structural type of a bijector with a state over time (see the module docstring for the maths)."""

    def init_state(self, params: Params, batch_shape: tuple[int, ...], dtype) -> State: ...

    def inverse_step(self, params: Params, state: State, x: Array, context: Array | None = None
                     ) -> tuple[Array, Array, State]: ...

    def forward_step(self, params: Params, state: State, z: Array, context: Array | None = None
                     ) -> tuple[Array, Array, State]: ...


class Prepared(NamedTuple):
    """Parameters laid out by a bijector's ``prepare`` for its one-frame passes; ``layout`` is the bijector's own."""

    layout: Any


def prepare(bijector, params: Params):
    """``bijector.prepare(params)``, or ``params`` unchanged for a bijector without the method. Compute it once per
    set of parameters (outside the loop over frames) and pass it to :func:`forward_step` or :func:`inverse_step`."""
    return bijector.prepare(params) if hasattr(bijector, "prepare") else params


def check_not_prepared(where: str, params) -> None:
    """The whole-sequence passes take the parameters themselves, not their one-frame layout."""
    if isinstance(params, Prepared):
        raise ValueError(f"{where}: got prepared parameters (flows.sequence.prepare), which only the one-frame passes "
                         f"(forward_step, inverse_step) take; pass the parameters themselves")


def is_stateful(bijector) -> bool:
    """True when ``bijector`` carries state over time (it has its own one-frame passes)."""
    return hasattr(bijector, "init_state")


def init_state(bijector, params: Params, batch_shape: tuple[int, ...], dtype=jnp.float32) -> State:
    """``bijector.init_state``, or ``()`` for a stateless bijector."""
    return bijector.init_state(params, tuple(batch_shape), dtype) if is_stateful(bijector) else ()


def precompute(bijector, prepared, state: State, context: Array | None = None):
    """What a one-frame pass can compute before it sees the frame (from prepared parameters, the state and the
    context alone): ``bijector.precompute(...)``, or None for a bijector without the method. Passing it to
    :func:`forward_step` or :func:`inverse_step` (``precomputed=``) gives the same frame; :class:`Stack` uses it to
    compute every copy's share before its loop over the copies."""
    return bijector.precompute(prepared, state, context) if hasattr(bijector, "precompute") else None


def inverse_step(bijector, params: Params, state: State, x: Array, context: Array | None = None, precomputed=None):
    """One frame in the normalising direction: ``(z_t, log_det_t, next state)``."""
    if is_stateful(bijector):
        if precomputed is None:
            return bijector.inverse_step(params, state, x, context)
        return bijector.inverse_step(params, state, x, context, precomputed)
    z, log_det = bijector.inverse(params, x, context)
    return z, log_det, state


def forward_step(bijector, params: Params, state: State, z: Array, context: Array | None = None, precomputed=None):
    """One frame in the generative direction: ``(x_t, log_det_t, next state)``."""
    if is_stateful(bijector):
        if precomputed is None:
            return bijector.forward_step(params, state, z, context)
        return bijector.forward_step(params, state, z, context, precomputed)
    x, log_det = bijector.forward(params, z, context)
    return x, log_det, state
