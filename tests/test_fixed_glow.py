"""The fixed-length multi-scale convolutional Glow."""

from __future__ import annotations

import functools
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax.flows import multiscale
from moglow_jax.flows.window_conv import WindowConv
from moglow_jax.models import fixed_glow as fg

from .conftest import x64_context
from .helpers import perturb

SMALL = fg.FixedGlowConfig(pose_dim=5, control_dim=2, num_levels=3, flow_steps=2, hidden=6, window=8)


@functools.cache
def _made(cfg, batch, frames, seed, dtype):
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(seed), 4)
    x = jax.random.normal(k1, (batch, frames, cfg.pose_dim), dtype)
    c = jax.random.normal(k2, (batch, frames, cfg.control_dim), dtype)
    params = jax.jit(lambda k, x, c: fg.init(cfg, k, x, c, dtype))(k3, x, c)  # one compilation, not op by op
    return params, perturb(params, k4), x, c


def make(cfg, batch=3, frames=8, seed=0, dtype=jnp.float32, perturbed=True):
    """Parameters (fresh containers: a test may edit them), poses and controls; built once per setting."""
    fresh, moved, x, c = _made(cfg, batch, frames, seed, jnp.dtype(dtype))
    return jax.tree_util.tree_map(lambda a: a, moved if perturbed else fresh), x, c


def test_invertible_and_log_det_matches_jacobian_in_float64():
    with x64_context():
        cfg = SMALL
        params, x, c = make(cfg, dtype=jnp.float64)
        eps, log_det = jax.jit(lambda p, x, c: fg.encode(cfg, p, x, c))(params, x, c)
        back = jax.jit(lambda p, e, c: fg.decode(cfg, p, e, c))(params, eps, c)
        np.testing.assert_allclose(back, x, rtol=1e-10, atol=1e-10)

        def flat_encode(xi, ci):
            e, _ = fg.encode(cfg, params, xi[None], ci[None])
            return jnp.concatenate([a.reshape(-1) for a in e])

        jac_logdet = jax.jit(jax.vmap(lambda xi, ci: jnp.linalg.slogdet(
            jax.jacfwd(lambda v: flat_encode(v.reshape(xi.shape), ci))(xi.reshape(-1)))[1]))
        np.testing.assert_allclose(jac_logdet(x, c), log_det, rtol=1e-8, atol=1e-8)


def test_split_log_density_adds_up():
    """log p(x) = sum over levels of each factored part's Gaussian log-density + log-dets of the steps."""
    with x64_context():
        cfg = SMALL
        params, x, c = make(cfg, dtype=jnp.float64)
        total = fg.log_likelihood(cfg, params, x, c)
        eps, log_det = fg.encode(cfg, params, x, c)
        parts = sum(jnp.sum(-0.5 * e**2 - 0.5 * jnp.log(2 * jnp.pi), axis=(-2, -1)) for e in eps)
        np.testing.assert_allclose(total, parts + log_det, rtol=1e-12)
        # Each part is a proper density: dims add up to T * D.
        assert sum(e[0].size for e in eps) == 8 * cfg.pose_dim


def test_squeeze_unsqueeze_are_inverses():
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 8, 5))
    np.testing.assert_array_equal(multiscale.unsqueeze(multiscale.squeeze(x)), x)
    np.testing.assert_array_equal(multiscale.squeeze(x)[:, 1, :5], x[:, 2])  # frames 2i, 2i+1 side by side
    np.testing.assert_array_equal(multiscale.squeeze(x)[:, 1, 5:], x[:, 3])


def test_receptive_field_of_the_coupling_network_is_three_frames():
    net = WindowConv(8)
    p = perturb(net.init(jax.random.PRNGKey(0), 3, 1, 6, jnp.float32), jax.random.PRNGKey(1))
    x = jax.random.normal(jax.random.PRNGKey(2), (1, 10, 4))
    jac = jax.jacfwd(lambda v: net.apply(p, v[..., :3], v[..., 3:])[0, 5])(x)  # output at frame 5
    touched = np.nonzero(np.abs(np.asarray(jac)).sum(axis=(0, 1, 3)))[0]
    np.testing.assert_array_equal(touched, [4, 5, 6])


def test_sampling_depends_on_controls_and_temperature():
    cfg = SMALL
    params, x, c = make(cfg)
    key = jax.random.PRNGKey(5)
    draw = jax.jit(lambda k, c, t: fg.sample(cfg, params, k, c, t))
    a = draw(key, c, 1.0)
    b = draw(key, c + 1.0, 1.0)
    assert a.shape == x.shape
    assert float(jnp.max(jnp.abs(a - b))) > 1e-3
    np.testing.assert_array_equal(draw(key, c, 1.0), a)
    t0 = draw(key, c, 0.0)
    np.testing.assert_allclose(t0, draw(jax.random.PRNGKey(9), c, 0.0), atol=1e-6)
    with pytest.raises(ValueError, match="temperature"):
        fg.sample(cfg, params, key, c, -1.0)


def test_long_sampling_joins_windows():
    cfg = SMALL
    params, x, c = make(cfg)
    long_c = jax.random.normal(jax.random.PRNGKey(3), (2, 29, cfg.control_dim))
    out = fg.sample_long(cfg, params, jax.random.PRNGKey(1), long_c, overlap=2)
    assert out.shape == (2, 29, cfg.pose_dim) and bool(jnp.all(jnp.isfinite(out)))


def test_fresh_model_gradients_finite_and_bad_shapes_raise():
    cfg = SMALL
    params, x, c = make(cfg)
    loss, grads = jax.jit(jax.value_and_grad(lambda p: fg.nll(cfg, p, x, c)))(params)
    assert np.isfinite(float(loss))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))
    with pytest.raises(ValueError, match=r"multiple of 2\^\(num_levels-1\) = 4"):
        fg.nll(cfg, params, x[:, :6], c[:, :6])
    with pytest.raises(ValueError, match=r"poses must have shape \(batch, frames, 5\)"):
        fg.nll(cfg, params, x[..., :4], c)
    with pytest.raises(ValueError, match="controls"):
        fg.nll(cfg, params, x, c[:, :4])


def test_bounded_scales_keep_generation_finite_where_the_networks_ask_for_extremes():
    """Generation divides by every coupling's scale and multiplies by every prior's: networks that ask for a
    near-zero coupling scale and a huge prior scale overflow the unbounded forms, not the default bounded ones."""
    legacy = replace(SMALL, scale_kind="sigmoid", prior_clamp=0.0)
    eps = [jnp.ones(s) for s in fg.latent_shapes(SMALL, 2, 8)]
    c = jnp.zeros((2, 8, SMALL.control_dim))
    outs = {}
    for cfg in (SMALL, legacy):
        params = make(cfg, batch=2, perturbed=False)[0]
        for level in params:
            net = level["steps"]["coupling"]["conditioner"]
            net["b3"] = net["b3"].at[..., 1::2].set(-50.0)  # raw scale
            level["prior"]["b"] = level["prior"]["b"].at[1::2].set(500.0)  # log-scale
        outs[cfg.scale_kind] = np.asarray(jax.jit(lambda p, e, c, cfg=cfg: fg.decode(cfg, p, e, c))(params, eps, c))
    assert not np.isfinite(outs["sigmoid"]).all()
    # Bounded: each prior scales by at most e^3 and each coupling step expands by at most e^2.
    assert np.isfinite(outs["exp"]).all() and np.abs(outs["exp"]).max() < 1e8


def test_saved_configurations_without_the_bounds_load_unbounded():
    from moglow_jax.runs.config import TrainConfig, build_config

    saved = build_config("tiny", model_type="fixed").to_dict()
    assert saved["model"]["scale_kind"] == "exp"
    for key in ("scale_kind", "clamp", "prior_clamp"):
        del saved["model"][key]
    old = TrainConfig.from_dict(saved).model
    assert (old.scale_kind, old.prior_clamp) == ("sigmoid", 0.0)
    with pytest.raises(ValueError, match="scale_kind must be 'exp' or 'sigmoid'"):
        fg.FixedGlowConfig(scale_kind="tanh")
