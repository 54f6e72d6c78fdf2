"""Elementwise transformers for couplings: what a coupling does to the channels it transforms.

A transformer is a frozen dataclass with static settings only. Given ``n`` transformed channels it asks the
conditioner for ``num_params(n)`` raw outputs ``h`` per example, and maps the channels one by one:

* ``normalise(x, h) -> (z, log_det)``: the normalising direction (data to latent), ``z_i = g(x_i; h)``,
  ``log_det = sum_i log g'(x_i; h)``;
* ``generate(z, h) -> (x, log_det)``: its inverse, ``x_i = g^{-1}(z_i; h)``, ``log_det = -sum_i log g'(x_i; h)``.

Shapes: ``x`` and ``z`` are ``batch + (n,)``, ``h`` is ``batch + (num_params(n),)``, ``log_det`` is ``batch``.
A conditioner that outputs zeros gives the identity for the spline and the distrax transformers built from
zero-centred parameters, and a constant scale for the affine forms (Glow's ``sigmoid(2)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from .base import Array

ScaleKind = Literal["sigmoid", "exp", "additive"]


@runtime_checkable
class Transformer(Protocol):
    """Structural type of an elementwise transformer (see the module docstring for the maths and shapes)."""

    def num_params(self, n: int) -> int: ...

    def normalise(self, x: Array, h: Array) -> tuple[Array, Array]: ...

    def generate(self, z: Array, h: Array) -> tuple[Array, Array]: ...


def coupling_scale(raw: Array, kind: ScaleKind, clamp: float = 2.0) -> tuple[Array, Array]:
    """``(scale, log_scale)`` from the conditioner's raw output.

    * ``sigmoid``: ``scale = sigmoid(raw + 2) + 1e-6`` (Glow's default; scale in (1e-6, 1 + 1e-6)).
    * ``exp``: ``log_scale = clamp * tanh(raw / clamp)``, a soft clamp to (-clamp, clamp).
    * ``additive``: ``scale = 1``.
    """
    if kind == "sigmoid":
        scale = jax.nn.sigmoid(raw + 2.0) + 1e-6
        return scale, jnp.log(scale)
    if kind == "exp":
        log_scale = clamp * jnp.tanh(raw / clamp)
        return jnp.exp(log_scale), log_scale
    if kind == "additive":
        return jnp.ones_like(raw), jnp.zeros_like(raw)
    raise ValueError(f"coupling scale must be 'sigmoid', 'exp' or 'additive', got {kind!r}")


@dataclass(frozen=True)
class Affine:
    """``z = (x + shift) * scale``: shift from the even outputs of ``h``, the raw scale from the odd ones (all
    outputs are the shift when ``additive``); ``scale`` from :func:`coupling_scale` with ``kind`` and ``clamp``."""

    kind: ScaleKind = "sigmoid"
    clamp: float = 2.0

    def __post_init__(self):
        if self.kind not in ("sigmoid", "exp", "additive"):
            raise ValueError(f"Affine: scale_kind must be 'sigmoid', 'exp' or 'additive', got {self.kind!r}")
        if not self.clamp > 0:
            raise ValueError(f"Affine: clamp must be > 0, got {self.clamp}")

    def num_params(self, n: int) -> int:
        return n if self.kind == "additive" else 2 * n

    def _shift_scale(self, h: Array) -> tuple[Array, Array, Array]:
        shift, raw = (h, jnp.zeros_like(h)) if self.kind == "additive" else (h[..., 0::2], h[..., 1::2])
        return (shift, *coupling_scale(raw, self.kind, self.clamp))

    def normalise(self, x: Array, h: Array) -> tuple[Array, Array]:
        shift, scale, log_scale = self._shift_scale(h)
        return (x + shift) * scale, jnp.sum(log_scale, axis=-1)

    def generate(self, z: Array, h: Array) -> tuple[Array, Array]:
        shift, scale, log_scale = self._shift_scale(h)
        return z / scale - shift, -jnp.sum(log_scale, axis=-1)


def _bin_sizes(raw: Array, total: float, min_size: float) -> Array:
    return jax.nn.softmax(raw, axis=-1) * (total - raw.shape[-1] * min_size) + min_size


def _knots(sizes: Array, low: float, high: float) -> Array:
    """Knot positions ``(..., K + 1)`` from bin sizes, the ends exactly at ``low`` and ``high``."""
    inner = low + jnp.cumsum(sizes[..., :-1], axis=-1)
    pad = jnp.ones(sizes.shape[:-1] + (1,), sizes.dtype)
    return jnp.concatenate([low * pad, inner, high * pad], axis=-1)


def _in_bin(values: Array, knots: Array, *tables: Array) -> list[Array]:
    """Each table's entries at the bin of ``values`` (``(..., n)``; knots and tables ``(..., n, K + 1)``): left and
    right entry of the bin whose interior knots lie at or below the value (the first or last bin outside)."""
    k = jnp.sum(values[..., None] >= knots[..., 1:-1], axis=-1, keepdims=True)
    out = []
    for table in (knots, *tables):
        out += [jnp.take_along_axis(table, k, -1)[..., 0], jnp.take_along_axis(table, k + 1, -1)[..., 0]]
    return out


@dataclass(frozen=True)
class RationalQuadraticSpline:
    """The monotone rational-quadratic spline of Durkan et al. (*Neural Spline Flows*, 2019) on ``[-bound, bound]``,
    the identity outside it.

    Per channel, ``3 * bins - 1`` raw outputs: ``bins`` widths and ``bins`` heights (a softmax scaled to the
    interval, each bin at least ``min_bin_size``) and the derivatives at the ``bins - 1`` inner knots
    (``softplus(raw + log(e^(1 - m) - 1)) + m`` with ``m = min_derivative``, so a raw 0 is slope 1); the end knots
    have slope 1, which joins the identity tails with a continuous derivative. A zero output is the identity.
    ``normalise`` evaluates the spline (``z = g(x)``), ``generate`` inverts it by the quadratic formula. The same
    parameterisation as ``distrax.RationalQuadraticSpline(..., boundary_slopes="identity")``.
    """

    bins: int = 8
    bound: float = 4.0
    min_bin_size: float = 1e-4
    min_derivative: float = 1e-4

    def __post_init__(self):
        if not isinstance(self.bins, int) or self.bins < 1:
            raise ValueError(f"RationalQuadraticSpline: bins must be an integer >= 1, got {self.bins!r}")
        if not self.bound > 0:
            raise ValueError(f"RationalQuadraticSpline: bound must be > 0, got {self.bound}")
        if not (self.min_bin_size > 0 and self.bins * self.min_bin_size < 2 * self.bound):
            raise ValueError(f"RationalQuadraticSpline: min_bin_size must be > 0 and bins * min_bin_size < 2 * bound, "
                             f"got min_bin_size={self.min_bin_size} with bins={self.bins}, bound={self.bound}")
        if not 0 < self.min_derivative < 1:
            raise ValueError(f"RationalQuadraticSpline: min_derivative must be in (0, 1), got {self.min_derivative}")

    def num_params(self, n: int) -> int:
        return n * (3 * self.bins - 1)

    def knots(self, h: Array) -> tuple[Array, Array, Array]:
        """``(x_knots, y_knots, derivatives)``, each ``batch + (n, bins + 1)``, from raw outputs ``batch + (n * (3K-1),)``."""
        k, b = self.bins, self.bound
        h = h.reshape(h.shape[:-1] + (-1, 3 * k - 1))
        xs = _knots(_bin_sizes(h[..., :k], 2 * b, self.min_bin_size), -b, b)
        ys = _knots(_bin_sizes(h[..., k : 2 * k], 2 * b, self.min_bin_size), -b, b)
        m = jnp.asarray(self.min_derivative, h.dtype)
        inner = jax.nn.softplus(h[..., 2 * k :] + jnp.log(jnp.expm1(1 - m))) + m
        ones = jnp.ones(h.shape[:-1] + (1,), h.dtype)
        return xs, ys, jnp.concatenate([ones, inner, ones], axis=-1)

    def _check(self, v: Array, h: Array) -> None:
        if h.shape[-1] != self.num_params(v.shape[-1]):
            raise ValueError(f"RationalQuadraticSpline: h must have {self.num_params(v.shape[-1])} entries for "
                             f"{v.shape[-1]} channels ({3 * self.bins - 1} per channel), got shape {tuple(h.shape)}")

    def _bin(self, v: Array, h: Array, along_y: bool):
        """The bin of each value (found along the x knots, or the y knots for the inverse): its left knot
        ``(x0, y0)``, width, height, slope ``s`` and end derivatives ``d0, d1``."""
        self._check(v, h)
        xs, ys, ds = self.knots(h)
        if along_y:
            y0, y1, x0, x1, d0, d1 = _in_bin(v, ys, xs, ds)
        else:
            x0, x1, y0, y1, d0, d1 = _in_bin(v, xs, ys, ds)
        width, height = x1 - x0, y1 - y0
        return x0, y0, width, height, height / width, d0, d1

    def _log_slope(self, xi, s, d0, d1):
        """``log g'`` at the bin's relative position ``xi`` (Durkan et al., eq. 5)."""
        t = xi * (1 - xi)
        return (2 * jnp.log(s) + jnp.log(d1 * xi**2 + 2 * s * t + d0 * (1 - xi) ** 2)
                - 2 * jnp.log(s + (d1 + d0 - 2 * s) * t))

    def _outside_identity(self, v, inside_value, log_slope, sign):
        inside = jnp.abs(v) < self.bound
        return jnp.where(inside, inside_value, v), sign * jnp.sum(jnp.where(inside, log_slope, 0.0), axis=-1)

    def normalise(self, x: Array, h: Array) -> tuple[Array, Array]:
        x0, y0, width, height, s, d0, d1 = self._bin(x, h, along_y=False)
        xi = jnp.clip((x - x0) / width, 0.0, 1.0)
        t = xi * (1 - xi)
        z = y0 + height * (s * xi**2 + d0 * t) / (s + (d1 + d0 - 2 * s) * t)
        return self._outside_identity(x, z, self._log_slope(xi, s, d0, d1), 1.0)

    def generate(self, z: Array, h: Array) -> tuple[Array, Array]:
        x0, y0, width, height, s, d0, d1 = self._bin(z, h, along_y=True)
        w = jnp.clip((z - y0) / height, 0.0, 1.0)
        slopes = d1 + d0 - 2 * s
        a, b, c = s - (d0 - slopes * w), d0 - slopes * w, -s * w
        # The root in [0, 1] (Durkan et al., eq. 29), in the form that does not cancel for either sign of b.
        root = jnp.sqrt(jnp.maximum(b**2 - 4 * a * c, 0.0))
        xi = jnp.where(b >= 0, 2 * c / jnp.where(b >= 0, -b - root, -1.0), (-b + root) / jnp.where(b >= 0, 1.0, 2 * a))
        xi = jnp.clip(xi, 0.0, 1.0)
        return self._outside_identity(z, x0 + xi * width, self._log_slope(xi, s, d0, d1), -1.0)


@dataclass(frozen=True)
class DistraxTransformer:
    """Any elementwise ``distrax`` bijector built from the conditioner's output.

    ``make(params)`` returns a distrax bijector with ``event_ndims_in = 0`` for ``params`` of shape
    ``batch + (n, params_per_channel)``; its ``forward`` is the generative direction (this library's convention
    and distrax's), so ``normalise`` is its ``inverse``. For example, an affine map with a free log-scale:
    ``DistraxTransformer(lambda p: distrax.ScalarAffine(shift=p[..., 0], log_scale=p[..., 1]), 2)``.
    ``make`` must be hashable (a function, not a lambda capturing arrays) for the coupling to stay static.
    """

    make: Callable
    params_per_channel: int

    def __post_init__(self):
        if not callable(self.make):
            raise ValueError(f"DistraxTransformer: make must be a callable returning a distrax bijector, got {self.make!r}")
        if not isinstance(self.params_per_channel, int) or self.params_per_channel < 1:
            raise ValueError(f"DistraxTransformer: params_per_channel must be an integer >= 1, "
                             f"got {self.params_per_channel!r}")

    def num_params(self, n: int) -> int:
        return n * self.params_per_channel

    def _bijector(self, v: Array, h: Array):
        if h.shape[-1] != self.num_params(v.shape[-1]):
            raise ValueError(f"DistraxTransformer: h must have {self.num_params(v.shape[-1])} entries for "
                             f"{v.shape[-1]} channels, got shape {tuple(h.shape)}")
        return self.make(h.reshape(h.shape[:-1] + (v.shape[-1], self.params_per_channel)))

    def normalise(self, x: Array, h: Array) -> tuple[Array, Array]:
        z, log_det = self._bijector(x, h).inverse_and_log_det(x)
        return z, jnp.sum(jnp.broadcast_to(log_det, x.shape), axis=-1)

    def generate(self, z: Array, h: Array) -> tuple[Array, Array]:
        x, log_det = self._bijector(z, h).forward_and_log_det(z)
        return x, jnp.sum(jnp.broadcast_to(log_det, z.shape), axis=-1)
