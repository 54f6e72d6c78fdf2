"""Fixed channel permutations (volume preserving: ``log_det = 0``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import jax.numpy as jnp
import numpy as np

from .base import Array, Params, check_input


@dataclass(frozen=True)
class Permute:
    """``z = x[..., order]`` in the normalising direction; ``order`` is a static tuple of indices."""

    dim: int
    order: tuple[int, ...]
    _inverse_order: tuple[int, ...] = field(init=False, repr=False, compare=False)

    needs_key: ClassVar[bool] = False

    def __post_init__(self):
        if sorted(self.order) != list(range(self.dim)):
            raise ValueError(f"Permute: order must be a permutation of range({self.dim}), got {self.order}")
        object.__setattr__(self, "_inverse_order", tuple(int(i) for i in np.argsort(self.order)))

    @classmethod
    def reverse(cls, dim: int) -> Permute:
        """Reverse the channel order (Glow's "reverse" option)."""
        return cls(dim, tuple(range(dim - 1, -1, -1)))

    @classmethod
    def shuffle(cls, dim: int, seed: int) -> Permute:
        """A fixed random permutation drawn from ``numpy.random.default_rng(seed)``."""
        return cls(dim, tuple(int(i) for i in np.random.default_rng(seed).permutation(dim)))

    def init(self, key: Array, x: Array, context: Array | None = None) -> Params:
        check_input("Permute.init", x, self.dim)
        return {}

    def inverse(self, params: Params, x: Array, context: Array | None = None) -> tuple[Array, Array]:
        x = check_input("Permute.inverse", x, self.dim)
        return x[..., jnp.array(self.order)], jnp.zeros(x.shape[:-1], x.dtype)

    def forward(self, params: Params, z: Array, context: Array | None = None) -> tuple[Array, Array]:
        z = check_input("Permute.forward", z, self.dim)
        return z[..., jnp.array(self._inverse_order)], jnp.zeros(z.shape[:-1], z.dtype)
