"""Elementwise transformers: the rational-quadratic spline against distrax's, identities at zero, errors.

Tolerances: 1e-10 absolute in float64 (values are O(1..10)); the round trip is checked on moderately curved
splines, where the inverse's quadratic formula is well conditioned."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax import flows

BINS, BOUND, CHANNELS = 5, 3.0, 4


def distrax_spline(h):
    """distrax's spline with the same raw outputs: its parameters add the two end slopes, which 'identity' fixes."""
    import distrax

    h = h.reshape(h.shape[:-1] + (CHANNELS, 3 * BINS - 1))
    zero = jnp.zeros(h.shape[:-1] + (1,), h.dtype)
    params = jnp.concatenate([h[..., : 2 * BINS], zero, h[..., 2 * BINS :], zero], axis=-1)
    return distrax.RationalQuadraticSpline(params, -BOUND, BOUND, boundary_slopes="identity", min_bin_size=1e-4,
                                           min_knot_slope=1e-4)


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_spline_equals_distrax_inside_and_outside_the_interval(scale, x64):
    spline = flows.RationalQuadraticSpline(BINS, BOUND)
    k_h, k_x = jax.random.split(jax.random.PRNGKey(0))
    h = scale * jax.random.normal(k_h, (200, spline.num_params(CHANNELS)), jnp.float64)
    x = 2.5 * jax.random.normal(k_x, (200, CHANNELS), jnp.float64)
    assert 0.1 < float(jnp.mean(jnp.abs(x) > BOUND)) < 0.5  # both regions are exercised
    # Both directions of both splines in one compiled function (eager, each operation would dispatch alone).
    both = jax.jit(lambda h, x: (spline.normalise(x, h), distrax_spline(h).forward_and_log_det(x)))
    (z, log_det), (z_ref, ld_ref) = both(h, x)
    np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(log_det, jnp.sum(ld_ref, -1), rtol=0, atol=1e-10)
    back = jax.jit(lambda h, z: (spline.generate(z, h), distrax_spline(h).inverse_and_log_det(z)))
    (x_back, ld_back), (x_ref, ld_back_ref) = back(h, z)
    np.testing.assert_allclose(x_back, x_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ld_back, jnp.sum(ld_back_ref, -1), rtol=0, atol=1e-10)
    if scale <= 0.5:
        np.testing.assert_allclose(x_back, x, rtol=0, atol=1e-10)
    outside = jnp.abs(x) >= BOUND
    np.testing.assert_array_equal(np.asarray(z)[np.asarray(outside)], np.asarray(x)[np.asarray(outside)])


def test_zero_output_is_the_identity_and_the_spline_is_monotone(x64):
    spline = flows.RationalQuadraticSpline(BINS, BOUND)
    x = jnp.linspace(-5.0, 5.0, 1001)[:, None]
    normalise = jax.jit(spline.normalise)
    z, log_det = normalise(x, jnp.zeros((1001, spline.num_params(1))))
    np.testing.assert_allclose(z, x, atol=1e-12)
    np.testing.assert_allclose(log_det, 0.0, atol=1e-12)
    h = jnp.broadcast_to(2.0 * jax.random.normal(jax.random.PRNGKey(1), (spline.num_params(1),), jnp.float64),
                         (1001, spline.num_params(1)))
    curved, _ = normalise(x, h)
    assert bool(jnp.all(jnp.diff(curved[:, 0]) > 0)) and float(jnp.max(jnp.abs(curved - x))) > 0.05
    # The derivative is continuous at the interval's ends (slope 1 on both sides).
    ends = jnp.array([-BOUND + 1e-9, BOUND - 1e-9])
    slope = jax.jit(jax.vmap(jax.grad(lambda v, hh: spline.normalise(v[None], hh)[0][0])))(ends, h[:2])
    np.testing.assert_allclose(slope, 1.0, atol=1e-4)


def test_transformer_settings_and_shapes_are_named():
    with pytest.raises(ValueError, match="bins must be an integer >= 1"):
        flows.RationalQuadraticSpline(0)
    with pytest.raises(ValueError, match="bins \\* min_bin_size < 2 \\* bound"):
        flows.RationalQuadraticSpline(10, 0.001, min_bin_size=0.01)
    with pytest.raises(ValueError, match="min_derivative must be in"):
        flows.RationalQuadraticSpline(4, min_derivative=1.0)
    with pytest.raises(ValueError, match="scale_kind must be"):
        flows.Affine("softplus")
    with pytest.raises(ValueError, match="params_per_channel must be an integer >= 1"):
        flows.DistraxTransformer(lambda p: p, 0)
    with pytest.raises(ValueError, match="transformer must have num_params"):
        flows.Coupling(4, None, "spline")
    spline = flows.RationalQuadraticSpline(4)
    with pytest.raises(ValueError, match="h must have 22 entries for 2 channels \\(11 per channel\\)"):
        spline.normalise(jnp.zeros((3, 2)), jnp.zeros((3, 20)))
    coupling = flows.Coupling.with_mlp(5, spline, hidden=(8,))
    assert coupling.conditioner_out_dim == 3 * 11
