"""A :class:`~moglow_jax.flows.compose.Stack` of sequence bijectors whose normalising pass runs as a wavefront.

``Wavefront(stack)`` computes the same function as ``stack`` (a test pins them equal, values and gradients) and
takes the same parameters. Only ``inverse`` differs: instead of running step 0 over all frames, then step 1, and so
on (``num_steps`` loops over time), it runs one loop of ``T + num_steps - 1`` iterations in which iteration ``i``
takes step ``k`` through frame ``i - k`` for all ``k`` at once, by the step's own one-frame pass
(:func:`moglow_jax.flows.sequence.inverse_step`) vectorised over the steps. Step ``k``'s frame ``t`` needs step
``k-1``'s output at frame ``t`` and its own state after frame ``t-1``, both made at iteration ``i-1``. Fewer,
larger loop iterations (batched matrix products over the steps) may pay on accelerators; on a 2-core CPU it
measured slower (``benchmarks/``), so it is opt-in.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import lax

from . import sequence
from .base import Array, Params, check_input
from .compose import Stack


@dataclass(frozen=True)
class Wavefront:
    """``stack`` with a wavefront ``inverse``. ``time_major``: sequences are ``(T,) + batch + (dim,)`` (else
    ``batch + (T, dim)``). ``remat``: rematerialise the loop body in the backward pass, saving only matrix-product
    outputs (``jax.checkpoint`` with ``dots_saveable``): less memory for a little recomputed elementwise work."""

    stack: Stack
    time_major: bool = False
    remat: bool = False

    @property
    def dim(self) -> int:
        return self.stack.dim

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        return self.stack.init(key, x, context)

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        return self.stack.forward(params, z, context)

    def init_state(self, params: Params, batch_shape: tuple[int, ...], dtype=jnp.float32):
        return self.stack.init_state(params, batch_shape, dtype)

    def inverse_step(self, params: Params, state, x: Array, context: Array | None = None):
        return self.stack.inverse_step(params, state, x, context)

    def forward_step(self, params: Params, state, z: Array, context: Array | None = None):
        return self.stack.forward_step(params, state, z, context)

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("Wavefront.inverse", x, self.dim)
        self.stack._check_params("inverse", params, x)
        to_time = (lambda a: a) if self.time_major else (lambda a: jnp.moveaxis(a, -2, 0))
        xs = to_time(x)
        cs = None if context is None else to_time(jnp.asarray(context))
        t_len, k_steps = xs.shape[0], self.stack.num_steps
        batch = xs.shape[1:-1]
        steps = jnp.arange(k_steps)
        one_frame = jax.vmap(lambda p, s, x_k, c_k: sequence.inverse_step(self.stack.step, p, s, x_k, c_k),
                             in_axes=(0, 0, 0, None if cs is None else 0))

        def body(carry, i):
            prev, state = carry
            frame = jnp.clip(i - steps, 0, t_len - 1)  # the frame each step works on
            valid = ((i - steps) >= 0) & ((i - steps) < t_len)
            inputs = jnp.concatenate([xs[jnp.minimum(i, t_len - 1)][None], prev[:-1]], axis=0)  # (K,) + batch + (D,)
            y, ld, new_state = one_frame(params, state, inputs, None if cs is None else cs[frame])
            keep = lambda new, old: jnp.where(valid.reshape((k_steps,) + (1,) * (new.ndim - 1)), new, old)
            return (y, jax.tree_util.tree_map(keep, new_state, state)), (y[-1], ld)

        if self.remat:
            body = jax.checkpoint(body, policy=jax.checkpoint_policies.dots_saveable)
        init = (jnp.zeros((k_steps,) + batch + (self.dim,), x.dtype), self.init_state(params, batch, x.dtype))
        _, (z, ld) = lax.scan(body, init, jnp.arange(t_len + k_steps - 1))
        z = z[k_steps - 1 :]  # frame t leaves the last step at iteration t + K - 1
        log_det = jnp.sum(ld[jnp.arange(t_len)[:, None] + steps[None, :], steps[None, :]], axis=1)  # (T,) + batch
        if self.time_major:
            return z, log_det
        return jnp.moveaxis(z, 0, -2), jnp.moveaxis(log_det, 0, -1)
