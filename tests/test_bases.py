"""Base distributions: densities against scipy.stats, sampling and temperature, and the base in the flows API
and in MoGlow's likelihood and sampler. Tolerances: densities 1e-10 (float64); moments from 40,000 draws 5%."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from moglow_jax import flows
from moglow_jax.models import moglow as mg

from .helpers import perturb

BASES = {"normal": flows.StandardNormal(), "student_t_2": flows.StudentT(2.0), "student_t_5": flows.StudentT(5.0)}


def scipy_log_pdf(name, z):
    if name == "normal":
        return stats.multivariate_normal(np.zeros(z.shape[-1]), np.eye(z.shape[-1])).logpdf(z)
    df = float(name.rsplit("_", 1)[1])
    return stats.multivariate_t(np.zeros(z.shape[-1]), np.eye(z.shape[-1]), df=df).logpdf(z)


@pytest.mark.parametrize("name", sorted(BASES))
def test_density_equals_scipy(name, x64):
    z = 3.0 * np.random.default_rng(0).standard_normal((50, 6))
    np.testing.assert_allclose(BASES[name].log_prob(jnp.asarray(z)), scipy_log_pdf(name, z), rtol=1e-10, atol=1e-10)
    if name != "normal":  # one dimension: the univariate Student-t
        df = BASES[name].df
        np.testing.assert_allclose(BASES[name].log_prob(jnp.asarray(z[:, :1])), stats.t(df).logpdf(z[:, 0]), rtol=1e-10)


@pytest.mark.parametrize("name", sorted(BASES))
def test_samples_follow_the_density_and_temperature_scales_them(name, x64):
    base = BASES[name]
    key = jax.random.PRNGKey(0)
    z = np.asarray(base.sample(key, (40_000, 3), jnp.float64))
    assert z.shape == (40_000, 3) and z.dtype == np.float64
    # Quartiles of one channel against the distribution's own (the multivariate t's marginal is t with df).
    marginal = stats.norm() if name == "normal" else stats.t(base.df)
    np.testing.assert_allclose(np.quantile(z[:, 0], [0.25, 0.5, 0.75]), marginal.ppf([0.25, 0.5, 0.75]), atol=0.03)
    # One scale per draw (a multivariate t): |z|^2 / 3 follows F(3, df), not the normal's chi^2 / 3.
    if name != "normal":
        np.testing.assert_allclose(np.median(np.sum(z**2, -1) / 3), stats.f(3, base.df).median(), rtol=0.05)
    np.testing.assert_allclose(base.sample(key, (40_000, 3), jnp.float64, 0.5), 0.5 * z, rtol=1e-12)
    np.testing.assert_array_equal(base.sample(key, (5, 3), jnp.float64, 0.0), np.zeros((5, 3)))


def test_bad_bases_are_named():
    with pytest.raises(ValueError, match="df .* must be a finite number > 0"):
        flows.StudentT(0.0)
    with pytest.raises(ValueError, match="base_df > 0"):
        mg.MoGlowConfig(base="student_t")
    with pytest.raises(ValueError, match="base 'normal' takes no degrees of freedom"):
        mg.MoGlowConfig(base_df=3.0)
    with pytest.raises(ValueError, match="base must be 'normal' or 'student_t'"):
        mg.MoGlowConfig(base="laplace")
    # On the command line the two settings arrive one by one and are checked together.
    from moglow_jax.runs import build_config

    cfg = build_config("tiny", ["base=student_t", "base_df=3", "transformer=spline"]).model
    assert (cfg.base, cfg.base_df, cfg.transformer) == ("student_t", 3.0, "spline")
    with pytest.raises(ValueError, match="base_df > 0"):
        build_config("tiny", ["base=student_t"])


def test_flow_with_a_student_t_base(x64):
    flow = flows.glow(4, 2, hidden=(8,))
    x = jax.random.normal(jax.random.PRNGKey(0), (16, 4), jnp.float64)
    params = perturb(flow.init(jax.random.PRNGKey(1), x), jax.random.PRNGKey(2))
    base = flows.StudentT(3.0)

    @jax.jit
    def compute(params, x):
        dist = flows.as_distribution(flow, params, base=base)
        samples, log_p = dist.sample_and_log_prob(seed=jax.random.PRNGKey(3), sample_shape=(7,))
        latents = base.sample(jax.random.PRNGKey(3), (7, 4), jnp.float64)
        return (flow.inverse(params, x), flows.log_prob(flow, params, x, base=base), samples, log_p,
                flows.log_prob(flow, params, samples, base=base), flow.forward(params, latents)[0])

    (z, log_det), log_p_x, samples, log_p, ours, decoded = compute(params, x)
    np.testing.assert_allclose(log_p_x, scipy_log_pdf("student_t_3", np.asarray(z)) + np.asarray(log_det), rtol=1e-10)
    np.testing.assert_allclose(log_p, ours, rtol=1e-10)
    np.testing.assert_allclose(samples, decoded, rtol=1e-10)


def test_moglow_likelihood_and_sampler_take_the_base():
    cfg = mg.MoGlowConfig(pose_dim=6, control_dim=2, tau=2, flow_steps=2, hidden=8, network="gru", dropout=0.0)
    key = jax.random.PRNGKey(0)
    poses, controls = jax.random.normal(key, (2, 10, 6)), jax.random.normal(key, (2, 10, 2))
    params = perturb(mg.init(cfg, key, poses, controls), jax.random.PRNGKey(1))
    student = replace(cfg, base="student_t", base_df=4.0)
    n = 8

    @jax.jit
    def compute(params):
        z = mg.encode(cfg, params, poses, controls)
        lls = [mg.frame_log_likelihood(cfg, params, poses, controls),
               mg.frame_log_likelihood(student, params, poses, controls),
               mg.frame_log_likelihood(cfg, params, poses, controls, base=flows.StudentT(4.0))]
        sampled = mg.sample(student, params, jax.random.PRNGKey(5), controls, poses[:, :2], 1.0, n)
        return z, lls, mg.encode(student, params, jnp.concatenate([poses[:, :2], sampled], 1), controls)

    z, (gauss_ll, t_ll, t_ll_given), encoded = compute(params)
    # The same flow: the two likelihoods differ by the two bases' densities of the same latents.
    np.testing.assert_allclose(t_ll - gauss_ll, flows.StudentT(4.0).log_prob(z) - flows.StandardNormal().log_prob(z),
                               rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(t_ll_given, t_ll, rtol=1e-6)
    # The sampler decodes the base's draws: its poses encode back to the Student-t latents of the same key.
    keys = jax.random.split(jax.random.PRNGKey(5), n)
    latents = jnp.stack([flows.StudentT(4.0).sample(k, (2, 6)) for k in keys], axis=1)
    np.testing.assert_allclose(encoded, latents, rtol=1e-3, atol=1e-3)
