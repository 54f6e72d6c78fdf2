"""The LSTM baselines: their training losses are the stated objectives, and their rollouts sample them."""

import math
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax.models import baselines, registry, windows

CFG = baselines.BaselineConfig(pose_dim=4, control_dim=2, tau=3, hidden=8, num_layers=2, dropout=0.0)


def _data(key, b=3, n=12):
    k1, k2 = jax.random.split(key)
    return jax.random.normal(k1, (b, n, CFG.pose_dim)), jax.random.normal(k2, (b, n, CFG.control_dim))


def _with_output(cfg, output, key):
    """Parameters with a random (not zero) output layer, so mean and scale vary by frame."""
    params = baselines.init(replace(cfg, output=output), key)
    w = params["out"]["w"]
    params["out"] = {"w": 0.3 * jax.random.normal(key, w.shape), "b": 0.1 * jax.random.normal(key, w.shape[1:])}
    return params


def _outputs(cfg, params, poses, controls):
    """The network's per-frame outputs, recomputed here from the documented inputs (cond_t)."""
    x, cond = windows.training_conditioning(cfg, poses, controls, jnp.zeros((poses.shape[0], 0)))
    return x, baselines.network(cfg).run_sequence(params, cond)


def test_gaussian_loss_is_the_diagonal_gaussian_nll():
    cfg = replace(CFG, output="gauss")
    poses, controls = _data(jax.random.PRNGKey(0))
    params = _with_output(cfg, "gauss", jax.random.PRNGKey(1))
    x, out = _outputs(cfg, params, poses, controls)
    mu, sigma = np.asarray(out[..., 0::2]), np.exp(np.asarray(out[..., 1::2]))
    # log N(x; mu, sigma^2) per dimension, from the density itself
    density = np.exp(-0.5 * ((np.asarray(x) - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    expected = -np.mean(np.log(density))
    np.testing.assert_allclose(float(baselines.loss(cfg, params, poses, controls)), expected, rtol=1e-5)
    spec = registry.spec("lstm_gauss")
    batch = {"poses": poses, "controls": controls}
    np.testing.assert_allclose(float(spec.eval_nll(cfg, params, batch)), expected, rtol=1e-5)


def test_mse_loss_is_the_mean_squared_error_and_has_no_likelihood():
    cfg = replace(CFG, output="mse")
    poses, controls = _data(jax.random.PRNGKey(2))
    params = _with_output(cfg, "mse", jax.random.PRNGKey(3))
    x, out = _outputs(cfg, params, poses, controls)
    np.testing.assert_allclose(float(baselines.loss(cfg, params, poses, controls)),
                               np.mean((np.asarray(out) - np.asarray(x)) ** 2), rtol=1e-5)
    assert registry.spec("lstm_mse").eval_nll is None


def _rollout_means(cfg, params, controls, x0, frames):
    """The per-frame output computed by teacher forcing on the rollout's own poses: what it must have sampled."""
    return lambda poses: _outputs(cfg, params, jnp.concatenate([x0, poses], axis=1),
                                  controls[:, : cfg.tau + frames])[1]


def test_mse_rollout_is_deterministic_and_consistent_with_teacher_forcing():
    cfg = replace(CFG, output="mse")
    params = _with_output(cfg, "mse", jax.random.PRNGKey(4))
    poses, controls = _data(jax.random.PRNGKey(5), n=3 + 8)
    x0 = poses[:, : cfg.tau]
    a = baselines.sample(cfg, params, jax.random.PRNGKey(6), controls, x0, 1.0, 8)
    b = baselines.sample(cfg, params, jax.random.PRNGKey(7), controls, x0, 0.3, 8)
    assert a.shape == (3, 8, cfg.pose_dim)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # ignores key and temperature
    # Each sampled pose is the network's output given the poses it generated before.
    np.testing.assert_allclose(_rollout_means(cfg, params, controls, x0, 8)(a), a, atol=1e-5)


def test_gaussian_rollout_draws_around_its_mean_with_its_scale():
    cfg = replace(CFG, output="gauss")
    params = _with_output(cfg, "gauss", jax.random.PRNGKey(8))
    poses, controls = _data(jax.random.PRNGKey(9), b=1, n=3 + 6)
    x0 = poses[:, : cfg.tau]
    mean_path = baselines.sample(cfg, params, jax.random.PRNGKey(0), controls, x0, 0.0, 6)
    out = _outputs(cfg, params, jnp.concatenate([x0, mean_path], axis=1), controls)[1]
    np.testing.assert_allclose(mean_path, out[..., 0::2], atol=1e-5)  # temperature 0: the means
    # Many characters at once, each with the same history for the first frame: its draws have the stated spread.
    many = 4000
    c = jnp.broadcast_to(controls, (many,) + controls.shape[1:])
    x = jnp.broadcast_to(x0, (many,) + x0.shape[1:])
    first = np.asarray(baselines.sample(cfg, params, jax.random.PRNGKey(1), c, x, 1.0, 1))[:, 0]
    mu, sigma = np.asarray(out[0, 0, 0::2]), np.exp(np.asarray(out[0, 0, 1::2]))
    np.testing.assert_allclose(first.mean(0), mu, atol=4 * sigma.max() / math.sqrt(many))
    np.testing.assert_allclose(first.std(0), sigma, rtol=0.06)


@pytest.mark.parametrize("name", ["lstm_mse", "lstm_gauss"])
def test_registry_rollout_is_the_baseline_sampler(name):
    spec = registry.spec(name)
    cfg = replace(spec.presets["tiny"], pose_dim=4, control_dim=2, tau=3)
    params = spec.init(cfg, jax.random.PRNGKey(0), {})
    poses, controls = _data(jax.random.PRNGKey(1), n=3 + 5)
    got = spec.rollout(cfg, params, jax.random.PRNGKey(2), controls, poses[:, :3], 1.0, 5, None)
    assert got.shape == (3, 5, 4) and spec.autoregressive and spec.context_frames(cfg) == 3
