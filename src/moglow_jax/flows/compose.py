"""Composition: ``Chain``, ``Invert`` and ``Stack`` (K identical steps under ``lax.scan``)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import lax

from . import sequence
from .base import Array, Bijector, Params, check_input, check_params_dtype


@dataclass(frozen=True)
class Chain:
    """Composition ``f = b_1 ∘ b_2 ∘ ... ∘ b_n`` (the distrax/TFP order).

    * ``forward`` (generative) applies ``b_n.forward`` first and ``b_1.forward`` last.
    * ``inverse`` (normalising) applies ``b_1.inverse`` first: the list reads in the data-to-latent
      order, so ``Chain([ActNorm, LULinear, AffineCoupling])`` is a Glow step as the paper draws it.
    * ``init`` initialises the members in the normalising order, feeding each the previous member's
      output, so data-dependent layers see the data they will normalise. The key is split among the members
      that use one (a member with ``needs_key = False``, such as ActNorm, gets None).

    ``params`` is a tuple with one entry per member, or a dict keyed by ``names`` when given
    (``Chain([ActNorm(d), LULinear(d), coupling], names=("actnorm", "linear", "coupling"))``).

    Over sequences (:mod:`.sequence`) the chain is a sequence bijector: its state holds one entry per member
    (a tuple, or a dict keyed by ``names``; ``()`` for a stateless member).
    """

    bijectors: tuple
    names: tuple | None = None

    def __init__(self, bijectors: Sequence[Bijector], names: Sequence[str] | None = None):
        bijectors = tuple(bijectors)
        if not bijectors:
            raise ValueError("Chain: needs at least one bijector")
        dims = {b.dim for b in bijectors}
        if len(dims) != 1:
            raise ValueError(f"Chain: all members must have the same dim, got {[b.dim for b in bijectors]}")
        if names is not None:
            names = tuple(names)
            if len(names) != len(bijectors) or len(set(names)) != len(names):
                raise ValueError(f"Chain: names must be {len(bijectors)} distinct strings, one per member, got {names}")
        object.__setattr__(self, "bijectors", bijectors)
        object.__setattr__(self, "names", names)

    @property
    def dim(self) -> int:
        return self.bijectors[0].dim

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        x = check_input("Chain.init", x, self.dim)
        params = []
        uses_key = [getattr(b, "needs_key", True) for b in self.bijectors]
        keys = iter(jax.random.split(key, sum(uses_key)) if any(uses_key) else ())
        for b, keyed in zip(self.bijectors, uses_key):
            p = b.init(next(keys) if keyed else None, x, context)
            x, _ = b.inverse(p, x, context)
            params.append(p)
        return self._pack(params)

    def _pack(self, entries):
        return tuple(entries) if self.names is None else dict(zip(self.names, entries))

    def _entries(self, where: str, params, what: str = "parameter") -> list:
        """The members' entries of ``params`` (or of a state), in the normalising order."""
        if self.names is not None:
            if not isinstance(params, dict) or set(params) != set(self.names):
                got = sorted(params) if isinstance(params, dict) else type(params).__name__
                raise ValueError(f"Chain.{where}: expected a dict of {what} entries keyed {list(self.names)}, got {got}")
            return [params[n] for n in self.names]
        if not isinstance(params, (tuple, list)) or len(params) != len(self.bijectors):
            got = len(params) if isinstance(params, (tuple, list)) else type(params).__name__
            raise ValueError(f"Chain.{where}: expected a tuple of {len(self.bijectors)} {what} entries (one per "
                             f"member), got {got}")
        return list(params)

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("Chain.inverse", x, self.dim)
        sequence.check_not_prepared("Chain.inverse", params)
        total = jnp.zeros(x.shape[:-1], x.dtype)
        for b, p in zip(self.bijectors, self._entries("inverse", params)):
            x, ld = b.inverse(p, x, context)
            total = total + ld
        return x, total

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        z = check_input("Chain.forward", z, self.dim)
        sequence.check_not_prepared("Chain.forward", params)
        total = jnp.zeros(z.shape[:-1], z.dtype)
        for b, p in zip(reversed(self.bijectors), reversed(self._entries("forward", params))):
            z, ld = b.forward(p, z, context)
            total = total + ld
        return z, total

    def init_state(self, params: Params | None, batch_shape: tuple[int, ...], dtype=jnp.float32):
        entries = [None] * len(self.bijectors) if params is None else self._entries("init_state", params)
        members = zip(self.bijectors, entries)
        return self._pack([sequence.init_state(b, p, batch_shape, dtype) for b, p in members])

    def prepare(self, params: Params) -> sequence.Prepared:
        """Every member's parameters laid out for the one-frame passes (:func:`sequence.prepare`)."""
        entries = self._entries("prepare", params)
        return sequence.Prepared(self._pack([sequence.prepare(b, p) for b, p in zip(self.bijectors, entries)]))

    def precompute(self, prepared: sequence.Prepared, state, context: Array | None = None):
        """Every member's :func:`sequence.precompute` (None for a member without one)."""
        entries = zip(self.bijectors, self._entries("precompute", prepared.layout),
                      self._entries("precompute", state, "state"))
        return self._pack([sequence.precompute(b, p, s, context) for b, p, s in entries])

    def _step(self, where: str, one_frame, params: Params, state, x: Array, context, reverse: bool, precomputed):
        x = check_input(f"Chain.{where}", x, self.dim)
        params = params.layout if isinstance(params, sequence.Prepared) else params
        pre = [None] * len(self.bijectors) if precomputed is None else self._entries(where, precomputed, "precomputed")
        members = list(zip(self.bijectors, self._entries(where, params), self._entries(where, state, "state"), pre))
        total, new_state = jnp.zeros(x.shape[:-1], x.dtype), [None] * len(members)
        for i in (range(len(members) - 1, -1, -1) if reverse else range(len(members))):
            b, p, s, c = members[i]
            x, ld, new_state[i] = one_frame(b, p, s, x, context, c)
            total = total + ld
        return x, total, self._pack(new_state)

    def inverse_step(self, params: Params, state, x: Array, context: Array | None = None, precomputed=None):
        return self._step("inverse_step", sequence.inverse_step, params, state, x, context, False, precomputed)

    def forward_step(self, params: Params, state, z: Array, context: Array | None = None, precomputed=None):
        return self._step("forward_step", sequence.forward_step, params, state, z, context, True, precomputed)


@dataclass(frozen=True)
class Invert:
    """The inverse bijector: ``Invert(b).forward = b.inverse`` and ``Invert(b).inverse = b.forward``.

    ``init`` delegates to ``b.init`` on the given ``x`` (for data-dependent layers, ``x`` is then taken
    as ``b``'s data-side batch).
    """

    bijector: Bijector

    @property
    def dim(self) -> int:
        return self.bijector.dim

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        return self.bijector.init(key, x, context)

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        return self.bijector.inverse(params, z, context)

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        return self.bijector.forward(params, x, context)

    def init_state(self, params: Params, batch_shape: tuple[int, ...], dtype=jnp.float32):
        return sequence.init_state(self.bijector, params, batch_shape, dtype)

    def inverse_step(self, params: Params, state, x: Array, context: Array | None = None):
        return sequence.forward_step(self.bijector, params, state, x, context)

    def forward_step(self, params: Params, state, z: Array, context: Array | None = None):
        return sequence.inverse_step(self.bijector, params, state, z, context)


#: Largest batch for which prepared one-frame passes compute every copy's :func:`sequence.precompute` share before the
#: loop over the copies; larger batches are bound by arithmetic, not by waiting, and compute it inside.
HOIST_MAX_BATCH = 8


@dataclass(frozen=True)
class Stack:
    """``num_steps`` copies of ``step`` with their own parameters, stacked on a leading axis.

    Equals ``Chain([step] * num_steps)`` with parameters ``params[k]`` for copy ``k``: ``inverse`` runs
    copy 0 first, ``forward`` runs copy ``num_steps - 1`` first. With ``unroll=False`` (default) the
    steps run under ``lax.scan``, so tracing and compiling cost the same for any ``num_steps``;
    ``unroll=True`` is a Python loop over the same parameters, kept as the reference for tests.

    Over sequences (:mod:`.sequence`) the stack is a sequence bijector: its state is every copy's state stacked on
    a leading ``num_steps`` axis, and the one-frame passes scan over the copies.
    """

    step: Bijector
    num_steps: int
    unroll: bool = False

    def __post_init__(self):
        if self.num_steps < 1:
            raise ValueError(f"Stack: num_steps must be >= 1, got {self.num_steps}")

    @property
    def dim(self) -> int:
        return self.step.dim

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        x = check_input("Stack.init", x, self.dim)

        def body(x, k):
            p = self.step.init(k, x, context)
            x, _ = self.step.inverse(p, x, context)
            return x, p

        _, params = lax.scan(body, x, jax.random.split(key, self.num_steps))
        return params

    def _check_params(self, where: str, params, x) -> None:
        leaves = jax.tree_util.tree_leaves(params)
        counts = {leaf.shape[0] if getattr(leaf, "ndim", 0) else None for leaf in leaves}
        if counts != {self.num_steps}:
            raise ValueError(f"Stack.{where}: parameters are stacked for {sorted(counts, key=str)} steps, the stack "
                             f"has num_steps={self.num_steps}")
        if x is not None:
            check_params_dtype(f"Stack.{where}", params, x)

    def _loop(self, fn, params, x, context, reverse: bool):
        sequence.check_not_prepared("Stack.forward" if reverse else "Stack.inverse", params)
        self._check_params("forward" if reverse else "inverse", params, x)
        total = jnp.zeros(x.shape[:-1], x.dtype)
        if self.unroll:
            order = range(self.num_steps - 1, -1, -1) if reverse else range(self.num_steps)
            for k in order:
                x, ld = fn(jax.tree_util.tree_map(lambda a: a[k], params), x, context)
                total = total + ld
            return x, total

        def body(carry, p):
            x, total = carry
            x, ld = fn(p, x, context)
            return (x, total + ld), None

        (x, total), _ = lax.scan(body, (x, total), params, reverse=reverse)
        return x, total

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("Stack.inverse", x, self.dim)
        return self._loop(self.step.inverse, params, x, context, reverse=False)

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        z = check_input("Stack.forward", z, self.dim)
        return self._loop(self.step.forward, params, z, context, reverse=True)

    def init_state(self, params: Params | None, batch_shape: tuple[int, ...], dtype=jnp.float32):
        """Every copy's initial state, stacked on a leading ``num_steps`` axis (``params=None``: a state that does
        not depend on the parameters, as every built-in one, broadcast over the copies)."""
        if params is None:
            one = sequence.init_state(self.step, None, batch_shape, dtype)
            return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (self.num_steps,) + jnp.shape(a)), one)
        return jax.vmap(lambda p: sequence.init_state(self.step, p, batch_shape, dtype))(params)

    def prepare(self, params: Params) -> sequence.Prepared:
        """A tuple of ``num_steps`` entries, copy ``k``'s parameters as their own arrays, each laid out by the step's
        ``prepare``. The one-frame passes then pick copy ``k``'s arrays with ``lax.switch`` (a scan that slices a
        stacked weight copies it every frame, which at batch 1 costs more than the product itself)."""
        self._check_params("prepare", params, None)
        copies = [jax.tree_util.tree_map(lambda a, k=k: a[k], params) for k in range(self.num_steps)]
        return sequence.Prepared(tuple(sequence.prepare(self.step, p) for p in copies))

    def _step_loop(self, where: str, one_frame, params: Params, state, x: Array, context, reverse: bool):
        x = check_input(f"Stack.{where}", x, self.dim)
        if isinstance(params, sequence.Prepared):
            return self._prepared_loop(where, one_frame, params.layout, state, x, context, reverse)
        self._check_params(where, params, x)

        def body(carry, xs):
            x, total = carry
            x, ld, s = one_frame(self.step, *xs, x, context)
            return (x, total + ld), s

        (x, total), state = lax.scan(body, (x, jnp.zeros(x.shape[:-1], x.dtype)), (params, state), reverse=reverse)
        return x, total, state

    def _prepared_loop(self, where: str, one_frame, copies: tuple, state, x: Array, context, reverse: bool):
        if len(copies) != self.num_steps:
            raise ValueError(f"Stack.{where}: prepared for {len(copies)} steps, the stack has num_steps={self.num_steps}")
        pre = None
        if math.prod(x.shape[:-1]) <= HOIST_MAX_BATCH:
            # Every copy's share that does not depend on the frame (for the built-in conditioners: the context's
            # projection and h_{t-1} @ w_hh), before the loop: the loop then waits only on what needs its input.
            shares = [sequence.precompute(self.step, p, jax.tree_util.tree_map(lambda a, k=k: a[k], state), context)
                      for k, p in enumerate(copies)]
            if jax.tree_util.tree_leaves(shares):
                pre = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *shares)
        branches = [lambda s, x, c, p=p: one_frame(self.step, p, s, x, context, c) for p in copies]

        def body(carry, xs):
            x, total = carry
            k, s, c = xs
            x, ld, s = lax.switch(k, branches, s, x, c)
            return (x, total + ld), s

        xs = (jnp.arange(self.num_steps), state, pre)
        (x, total), state = lax.scan(body, (x, jnp.zeros(x.shape[:-1], x.dtype)), xs, reverse=reverse)
        return x, total, state

    def inverse_step(self, params: Params, state, x: Array, context: Array | None = None):
        return self._step_loop("inverse_step", sequence.inverse_step, params, state, x, context, reverse=False)

    def forward_step(self, params: Params, state, z: Array, context: Array | None = None):
        return self._step_loop("forward_step", sequence.forward_step, params, state, z, context, reverse=True)
