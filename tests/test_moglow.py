"""MoGlow: exact likelihood, training/streaming agreement, sampling and encoding, errors."""

from __future__ import annotations

import math
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax.flows import LULinear
from moglow_jax.models import moglow as mg
from moglow_jax.models import registry
from moglow_jax.models.foot_carry import FootCarry

from .helpers import perturb

TINY = mg.MoGlowConfig(pose_dim=7, control_dim=3, tau=3, lookahead=0, flow_steps=3, hidden=8, dropout=0.5)


def make(cfg, batch=2, frames=12, seed=0, scale=0.1):
    k1, k2, k3, k4, k5 = jax.random.split(jax.random.PRNGKey(seed), 5)
    poses = jax.random.normal(k1, (batch, frames, cfg.pose_dim))
    controls = jax.random.normal(k2, (batch, frames, cfg.control_dim))
    g = jax.random.normal(k5, (batch, cfg.global_dim)) if cfg.global_dim else None
    params = perturb(mg.init(cfg, k3, poses, controls, g), k4, scale)
    return params, poses, controls, g


def stream_log_likelihood(cfg, params, poses, controls, g):
    """Frame-by-frame evaluation through the streaming path."""
    state = mg.initial_state(cfg, poses[:, : cfg.tau], controls[:, : cfg.tau + cfg.lookahead], g)
    step = jax.jit(lambda s, x, c: mg.log_prob_step(cfg, params, s, x, c))
    out = []
    for t in range(cfg.tau, poses.shape[1] - cfg.lookahead):
        lp, _, state = step(state, poses[:, t], controls[:, t + cfg.lookahead])
        out.append(lp)
    return jnp.stack(out, axis=1)


VARIANTS = {
    "lstm": TINY,
    "lstm_one_bias": replace(TINY, two_biases=False),
    "gru": replace(TINY, network="gru"),
    "ff": replace(TINY, network="ff"),
    "tcn": replace(TINY, network="tcn", num_layers=3),
    "gtcn": replace(TINY, network="gtcn", num_layers=3),
    "lookahead_global": replace(TINY, lookahead=2, global_dim=4),
    "exp_scale_no_past": replace(TINY, scale_kind="exp", tau=0),
    "spline_student_t": replace(TINY, network="gru", transformer="spline", spline_bins=4, spline_bound=3.0,
                                base="student_t", base_df=3.0),
    # Two carried joints (features 0-2 and 3-5) sharing the contact feature 6.
    "foot_carry": replace(TINY, network="gtcn", num_layers=3, carry=FootCarry(
        ((0, 1, 2), (3, 4, 5)), (6, 6), ((0.1, 0.9, -0.1), (0.2, 0.1, 0.3)), ((0.2, 0.05, 0.3), (0.25, 0.04, 0.2)),
        (0.4, 0.4), (0.5, 0.5), ((0.1, 0.5, 0.2), (0.3, 0.2, 0.05)), ((0.6, 0.9, 0.7), (0.8, 0.5, 0.4)),
        (0.0, 0.05, 0.0), (0.01, 0.02, 0.03))),
}
# The same, weighted by the frame's own contact (a triangular map: the contact passes unchanged and weights the joints).
VARIANTS["foot_carry_current"] = replace(VARIANTS["foot_carry"], carry=replace(VARIANTS["foot_carry"].carry,
                                                                               weight="current"))
# Weighted by either frame's contact, read as set above 0.5 (a step in the contact; still triangular).
VARIANTS["foot_carry_level"] = replace(VARIANTS["foot_carry"], carry=replace(VARIANTS["foot_carry"].carry,
                                                                             weight="either", contact="level"))


# Every conditioner's one-frame passes equal its whole-sequence pass (test_sequence.py); here the model's windows,
# conditioning and state handling on top of them.
@pytest.mark.parametrize("name", ["lstm", "gtcn", "lookahead_global", "exp_scale_no_past", "spline_student_t",
                                  "foot_carry", "foot_carry_current", "foot_carry_level"])
def test_scanned_nll_equals_streaming_evaluation(name):
    cfg = VARIANTS[name]
    params, poses, controls, g = make(cfg)
    scanned = jax.jit(lambda p: mg.frame_log_likelihood(cfg, p, poses, controls, g))(params)
    streamed = stream_log_likelihood(cfg, params, poses, controls, g)
    assert scanned.shape == (2, 12 - cfg.tau - cfg.lookahead)
    nll_scan = -float(jnp.mean(scanned)) / cfg.pose_dim
    nll_stream = -float(jnp.mean(streamed)) / cfg.pose_dim
    assert abs(nll_scan - nll_stream) <= 1e-5 * max(1.0, abs(nll_scan))
    np.testing.assert_allclose(scanned, streamed, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("name", ["lstm", "gru", "tcn", "lookahead_global", "spline_student_t", "foot_carry",
                                  "foot_carry_current", "foot_carry_level"])
def test_sample_from_latents_then_encode_returns_latents(name):
    cfg = VARIANTS[name]
    params, poses, controls, g = make(cfg, frames=15)
    frames = 15 - cfg.tau - cfg.lookahead
    latents = jax.random.normal(jax.random.PRNGKey(7), (2, frames, cfg.pose_dim))
    decoded = jax.jit(lambda p: mg.sample_from_latents(cfg, p, latents, controls, poses[:, : cfg.tau], g))(params)
    full = jnp.concatenate([poses[:, : cfg.tau], decoded, poses[:, : cfg.lookahead]], axis=1)  # lookahead padding
    z = mg.encode(cfg, params, full, controls, g)
    np.testing.assert_allclose(z, latents, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("weight,contact", [("previous", "clipped"), ("current", "clipped"), ("either", "clipped"),
                                            ("previous", "level"), ("either", "level"), ("both", "level")])
def test_carry_log_det_is_its_jacobian(weight, contact, x64):
    """The carry's log-determinant per frame is log |det d(carry_normalise)/dx| (float64, autodiff Jacobian), for
    contacts inside and outside [0, 1] (and on both sides of the level); generating inverts it."""
    cfg = replace(VARIANTS["foot_carry"], carry=replace(VARIANTS["foot_carry"].carry, weight=weight, contact=contact))
    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    cond = jax.random.normal(k1, (6, cfg.tau * (cfg.pose_dim + cfg.control_dim) + cfg.control_dim), jnp.float64)
    x = jax.random.normal(k2, (6, cfg.pose_dim), jnp.float64) * 1.5
    y, log_det = mg.carry_normalise(cfg, x, cond)
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda v, c: mg.carry_normalise(cfg, v, c)[0])))(x, cond)
    np.testing.assert_allclose(log_det, jnp.linalg.slogdet(jac)[1], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(mg.carry_generate(cfg, y, cond), x, rtol=1e-12, atol=1e-12)
    assert float(jnp.max(jnp.abs(log_det))) > 0.1  # some frames are carried


def test_sampling_keys_and_temperature():
    cfg = TINY
    params, poses, controls, _ = make(cfg, frames=20)
    sampler = mg.make_sampler(cfg, 17)
    x0 = poses[:, : cfg.tau]
    a = sampler(params, jax.random.PRNGKey(1), controls, x0, 1.0)
    b = sampler(params, jax.random.PRNGKey(1), controls, x0, 1.0)
    c = sampler(params, jax.random.PRNGKey(2), controls, x0, 1.0)
    assert a.shape == (2, 17, cfg.pose_dim)
    np.testing.assert_array_equal(a, b)
    assert float(jnp.max(jnp.abs(a - c))) > 1e-2
    # Temperature 0 is z = 0 exactly, whatever the key.
    t0a = sampler(params, jax.random.PRNGKey(1), controls, x0, 0.0)
    t0b = sampler(params, jax.random.PRNGKey(9), controls, x0, 0.0)
    np.testing.assert_array_equal(t0a, t0b)
    zeros = mg.sample_from_latents(cfg, params, jnp.zeros((2, 17, cfg.pose_dim)), controls, x0)
    np.testing.assert_allclose(t0a, zeros, rtol=1e-6, atol=1e-6)
    # Lower temperature, smaller spread around the mean path.
    spread = lambda t: float(jnp.std(sampler(params, jax.random.PRNGKey(3), controls, x0, t) - t0a))
    assert spread(0.3) < spread(1.0)
    with pytest.raises(ValueError, match="temperature"):
        sampler(params, jax.random.PRNGKey(1), controls, x0, -0.5)
    with pytest.raises(ValueError, match="temperature"):
        mg.sample(cfg, params, jax.random.PRNGKey(1), controls, x0, float("nan"), 17)


def test_streaming_step_equals_scanned_rollout():
    cfg = VARIANTS["lookahead_global"]
    params, poses, controls, g = make(cfg, frames=16)
    n = 16 - cfg.tau - cfg.lookahead
    key = jax.random.PRNGKey(4)
    scanned = mg.sample(cfg, params, key, controls, poses[:, : cfg.tau], 0.8, n, g)
    state = mg.initial_state(cfg, poses[:, : cfg.tau], controls[:, : cfg.tau + cfg.lookahead], g)
    step = jax.jit(lambda s, c, k: mg.step(cfg, params, s, c, k, 0.8))
    out = []
    for i, k in enumerate(jax.random.split(key, n)):
        pose, state = step(state, controls[:, cfg.tau + cfg.lookahead + i], k)
        out.append(pose)
    np.testing.assert_allclose(jnp.stack(out, 1), scanned, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind", ["additive", "sigmoid"])
def test_fresh_model_nll_by_hand(kind):
    """K = 1, fresh: actnorm whitens each channel of the predicted frames, the LU layer is a rotation
    and the coupling outputs zero, so on the init batch
    NLL/dim = 0.5 log(2 pi) + 0.5 m2 + mean_c log(std_c) - (D_b / D) log s,
    with s = 1 (additive) or sigmoid(2) + 1e-6, and m2 the mean square of z (1 when additive)."""
    cfg = replace(TINY, flow_steps=1, scale_kind=kind, pose_dim=6)
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    poses = jax.random.normal(k1, (16, 20, 6)) * jnp.array([1.0, 2.0, 0.5, 3.0, 1.5, 0.7]) + 0.3
    controls = jax.random.normal(k2, (16, 20, 3))
    params = mg.init(cfg, jax.random.PRNGKey(3), poses, controls)
    got = float(mg.nll(cfg, params, poses, controls))
    x = np.asarray(poses[:, cfg.tau :], np.float64).reshape(-1, 6)
    log_std = np.mean(np.log(x.std(0) + 1e-6))
    if kind == "additive":
        s, m2 = 1.0, 1.0
    else:
        s = 1.0 / (1.0 + math.exp(-2.0)) + 1e-6
        w = np.asarray(LULinear(6).weight(jax.tree_util.tree_map(lambda a: a[0], params["linear"])), np.float64)
        y = ((x - x.mean(0)) / (x.std(0) + 1e-6)) @ w.T
        y[:, 3:] *= s
        m2 = np.mean(y**2)
    expected = 0.5 * math.log(2 * math.pi) + 0.5 * m2 + log_std - 0.5 * math.log(s)
    assert abs(got - expected) < 1e-4, (got, expected)


def test_gradients_finite_and_dropout_changes_only_past_poses():
    cfg = TINY
    params, poses, controls, _ = make(cfg)
    loss, grads = jax.jit(jax.value_and_grad(lambda p, k: mg.nll(cfg, p, poses, controls, dropout_key=k)))(
        params, jax.random.PRNGKey(0)
    )
    assert np.isfinite(float(loss))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))
    assert float(jnp.max(jnp.abs(grads["coupling"]["conditioner"]["net"][0]["w_ih"]))) > 0
    # Dropout zeroes whole past-pose slots and never touches controls.
    g0 = jnp.zeros((2, 0))
    keep = jnp.zeros((2, 12 - cfg.tau, cfg.tau))
    dropped = mg.conditioning(cfg, poses, controls, g0, keep)
    full = mg.conditioning(cfg, poses, controls, g0)
    np.testing.assert_array_equal(dropped[..., : cfg.tau * cfg.pose_dim], 0.0)
    np.testing.assert_array_equal(dropped[..., cfg.tau * cfg.pose_dim :], full[..., cfg.tau * cfg.pose_dim :])
    # cond_t holds x_{t-tau} .. x_{t-1}, oldest first, then c_{t-tau} .. c_{t+lambda}.
    np.testing.assert_array_equal(full[:, 0, : cfg.pose_dim], poses[:, 0])
    np.testing.assert_array_equal(full[:, 0, (cfg.tau - 1) * cfg.pose_dim : cfg.tau * cfg.pose_dim], poses[:, cfg.tau - 1])
    np.testing.assert_array_equal(full[:, 0, -cfg.control_dim :], controls[:, cfg.tau])
    # Training-mode loss differs from evaluation (dropout is really applied).
    assert float(loss) != float(mg.nll(cfg, params, poses, controls))


def test_history_dropout_drops_whole_windows():
    cfg = replace(TINY, dropout=0.0, history_dropout=0.5)
    keep = np.asarray(mg.dropout_mask(cfg, jax.random.PRNGKey(3), 400, 12))
    per_window = keep.reshape(400, -1)
    assert np.all(per_window.all(axis=1) | ~per_window.any(axis=1)), "a window is dropped whole or kept whole"
    dropped = 1.0 - per_window.all(axis=1).mean()
    assert abs(dropped - 0.5) < 0.1, dropped  # binomial(400, 0.5): std 0.025
    # Beside per-slot dropout the kept windows still drop single slots; the dropped ones drop every slot.
    both = np.asarray(mg.dropout_mask(replace(cfg, dropout=0.3), jax.random.PRNGKey(3), 400, 12)).reshape(400, -1)
    slot_rate = 1.0 - both[both.any(axis=1)].mean()
    assert 0.2 < slot_rate < 0.4, slot_rate
    # Without it the mask is the per-slot one drawn from the same key, so runs saved before it reproduce.
    plain = replace(TINY, dropout=0.3)
    np.testing.assert_array_equal(mg.dropout_mask(plain, jax.random.PRNGKey(3), 4, 12),
                                  jax.random.bernoulli(jax.random.PRNGKey(3), 0.7, (4, 12 - plain.tau, plain.tau)))
    # Training draws the mask when only the whole-window dropout is on.
    assert "keep" in registry.spec("moglow").noise(cfg, jax.random.PRNGKey(0), 2, 12)
    assert registry.spec("moglow").noise(replace(cfg, history_dropout=0.0), jax.random.PRNGKey(0), 2, 12) == {}
    with pytest.raises(ValueError, match=r"MoGlowConfig.history_dropout must be in \[0, 1\)"):
        replace(TINY, history_dropout=1.0)


def test_paper_parameter_counts():
    cfg = mg.preset("paper")
    shapes = jax.eval_shape(lambda: mg.init(cfg, jax.random.PRNGKey(0), jnp.zeros((2, 11, 63)), jnp.zeros((2, 11, 3))))
    assert mg.count_parameters(shapes) == 73_794_544
    cfg1 = replace(cfg, two_biases=False)
    shapes1 = jax.eval_shape(lambda: mg.init(cfg1, jax.random.PRNGKey(0), jnp.zeros((2, 11, 63)), jnp.zeros((2, 11, 3))))
    assert mg.count_parameters(shapes1) == 73_729_008


def test_bad_inputs_raise_clear_errors():
    cfg = TINY
    params, poses, controls, _ = make(cfg)
    with pytest.raises(ValueError, match=r"poses must have shape \(batch, frames, 7\)"):
        mg.nll(cfg, params, poses[..., :6], controls)
    with pytest.raises(ValueError, match=r"controls must have shape \(batch, frames, 3\)"):
        mg.nll(cfg, params, poses, controls[..., :2])
    with pytest.raises(ValueError, match="at least tau"):
        mg.nll(cfg, params, poses[:, :3], controls[:, :3])
    with pytest.raises(ValueError, match="floating"):
        mg.nll(cfg, params, poses.astype(jnp.int32), controls)
    with pytest.raises(ValueError, match="need tau \\+ num_frames"):
        mg.sample(cfg, params, jax.random.PRNGKey(0), controls, poses[:, : cfg.tau], 1.0, 50)
    with pytest.raises(ValueError, match="initial_poses must have shape"):
        mg.sample(cfg, params, jax.random.PRNGKey(0), controls, poses[:, :2], 1.0, 5)
    with pytest.raises(ValueError, match="global_cond"):
        mg.nll(cfg, params, poses, controls, jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="unknown MoGlow preset"):
        mg.preset("huge")


def _f64(tree):
    return jax.tree_util.tree_map(lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


@pytest.mark.parametrize("name, batch", [("lstm_one_bias", 2), ("lstm", 11), ("gru", 2), ("ff", 2), ("tcn", 11),
                                         ("gtcn", 2), ("lookahead_global", 11), ("spline_student_t", 2)])
def test_generation_plan_equals_the_plain_flow(name, batch, x64):
    """The generation plan (the flow's parameters prepared for its one-frame passes) and the flow's forward_step on
    the stacked parameters decode the same latent to the same pose and state (float64, 1e-10), for every
    conditioner."""
    cfg = VARIANTS[name]
    params, poses, controls, g = make(cfg, batch=batch)
    params, poses, controls = _f64(params), poses.astype(jnp.float64), controls.astype(jnp.float64)
    state = mg.initial_state(cfg, poses[:, : cfg.tau], controls[:, : cfg.tau + cfg.lookahead], g)
    z = jax.random.normal(jax.random.PRNGKey(3), (batch, cfg.pose_dim), jnp.float64)
    c = controls[:, cfg.tau + cfg.lookahead]
    run = jax.jit(lambda p, s, c, z, plan: mg.generate_from_latent(cfg, p, s, c, z, None if plan else False),
                  static_argnums=4)
    fast, s_fast = run(params, state, c, z, True)
    plain, s_plain = run(params, state, c, z, False)
    np.testing.assert_allclose(fast, plain, rtol=1e-10, atol=1e-10)
    for a, b in zip(jax.tree_util.tree_leaves(s_fast), jax.tree_util.tree_leaves(s_plain)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_fused_backward_off_gives_forward_mode_and_the_same_gradient(x64):
    cfg = replace(TINY, dropout=0.0)
    params, poses, controls, _ = make(cfg)
    params, poses, controls = _f64(params), poses.astype(jnp.float64), controls.astype(jnp.float64)
    plain = replace(cfg, fused_backward=False)
    loss = lambda c: (lambda p: mg.nll(c, p, poses, controls))
    g_fused = jax.grad(loss(cfg))(params)
    g_plain = jax.grad(loss(plain))(params)
    for a, b in zip(jax.tree_util.tree_leaves(g_fused), jax.tree_util.tree_leaves(g_plain)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    # Forward mode through the plain path: d NLL / d (output bias of step 0) by jacfwd equals reverse mode.
    out = lambda tree: tree["coupling"]["conditioner"]["out"]

    def with_bias(b):
        p = jax.tree_util.tree_map(lambda a: a, params)
        out(p)["b"] = out(p)["b"].at[0].set(b)
        return p

    b0 = out(params)["b"][0]
    np.testing.assert_allclose(jax.jacfwd(lambda b: mg.nll(plain, with_bias(b), poses, controls))(b0),
                               out(g_plain)["b"][0], rtol=1e-9, atol=1e-12)
    with pytest.raises(TypeError):  # the hand-written backward pass has no forward-mode rule
        jax.jacfwd(lambda b: mg.nll(cfg, with_bias(b), poses, controls))(b0)


def test_compiled_sampler_equals_sample_in_float64(x64):
    cfg = TINY
    params, poses, controls, _ = make(cfg)
    params, poses, controls = _f64(params), poses.astype(jnp.float64), controls.astype(jnp.float64)
    key = jax.random.PRNGKey(5)
    want = mg.sample(cfg, params, key, controls, poses[:, : cfg.tau], 0.7, 6)
    got = mg.make_sampler(cfg, 6)(params, key, controls, poses[:, : cfg.tau], 0.7)
    assert got.dtype == jnp.float64
    # Two programs (jit of the whole rollout, and the rollout's scan called eagerly): XLA may fuse them differently
    # on another CPU, so equal to float64 rounding, not bit for bit.
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12, atol=1e-12)
    # The rollout that sampling and evaluation share: the same poses, one compilation for every temperature.
    rollout = registry.compiled_rollout("moglow", cfg)
    np.testing.assert_allclose(np.asarray(rollout(params, key, controls, poses[:, : cfg.tau], 0.7, 6)), np.asarray(want),
                               rtol=1e-12, atol=1e-12)
    jitted = registry._jitted_rollout(registry.spec("moglow").rollout, cfg)
    compiled = jitted._cache_size()  # this worker's other tests may have compiled it for other shapes
    cold = mg.sample(cfg, params, key, controls, poses[:, : cfg.tau], 0.0, 6)
    np.testing.assert_allclose(np.asarray(rollout(params, key, controls, poses[:, : cfg.tau], 0.0, 6)), np.asarray(cold),
                               rtol=1e-12, atol=1e-12)
    assert jitted._cache_size() == compiled  # another temperature, no new compilation
    with pytest.raises(ValueError, match="temperature must be a finite number >= 0, got -1"):
        rollout(params, key, controls, poses[:, : cfg.tau], -1, 6)


def test_latents_of_the_wrong_shape_are_named():
    params, poses, controls, _ = make(TINY)
    with pytest.raises(ValueError, match=r"latents must have shape \(batch, frames, 7\)"):
        mg.sample_from_latents(TINY, params, jnp.zeros((2, 5, 6)), controls, poses[:, :3])
    with pytest.raises(ValueError, match=r"latents batch 3 != initial_poses batch 2"):
        mg.sample_from_latents(TINY, params, jnp.zeros((3, 5, 7)), controls, poses[:, :3])
    state = mg.initial_state(TINY, poses[:, :3], controls[:, :3])
    with pytest.raises(ValueError, match=r"z must have shape \(2, 7\)"):
        mg.generate_from_latent(TINY, params, state, controls[:, 3], jnp.zeros((2, 6)))


def test_states_from_another_model_and_bad_options_are_named():
    params, poses, controls, _ = make(TINY)
    other = replace(TINY, hidden=5)
    state = mg.initial_state(other, poses[:, :3], controls[:, :3])
    with pytest.raises(ValueError, match=r"the state does not belong to this model"):
        mg.step(TINY, params, state, controls[:, 3], jax.random.PRNGKey(0))
    good = mg.initial_state(TINY, poses[:, :3], controls[:, :3])
    with pytest.raises(ValueError, match=r"pose must have shape \(2, 7\)"):
        mg.log_prob_step(TINY, params, good, poses[:, 3, :6], controls[:, 3])
    with pytest.raises(ValueError, match="scale_kind must be"):
        replace(TINY, scale_kind="softplus")


@pytest.mark.parametrize("name", ["gtcn", "lookahead_global", "foot_carry_level"])
def test_masked_nll_is_the_nll_of_the_window_cut_at_its_padding(name, x64):
    """A window whose last frames are padding (``frame_mask`` 0, as the training sampler pads a short clip) scores
    as the window cut where the padding starts: the conditioners are causal, and a predicted frame counts only when
    the frames its conditioning reads (``lookahead`` after it) are real. Whatever the padding holds."""
    cfg = VARIANTS[name]
    params, poses, controls, g = (_f64(a) for a in make(cfg, batch=2, frames=14))
    real = (14, 9)  # the second window's clip ends after 9 frames
    mask = np.ones((2, 14))
    mask[1, real[1]:] = 0
    junk = jax.random.normal(jax.random.PRNGKey(3), poses.shape, jnp.float64) * 5.0
    padded = jnp.where(mask[..., None] > 0, poses, junk)
    got = mg.nll(cfg, params, padded, jnp.where(mask[..., None] > 0, controls, 3.0), g, frame_mask=jnp.asarray(mask))
    per_frame = []
    for b, n in enumerate(real):
        gb = None if g is None else g[b : b + 1]
        ll = mg.frame_log_likelihood(cfg, params, poses[b : b + 1, :n], controls[b : b + 1, :n], gb)
        per_frame.append(np.asarray(ll).ravel())
    want = -np.concatenate(per_frame).mean() / cfg.pose_dim
    np.testing.assert_allclose(float(got), want, rtol=1e-10)
    # An all-real mask is the plain mean.
    full = mg.nll(cfg, params, poses, controls, g, frame_mask=jnp.ones((2, 14)))
    np.testing.assert_allclose(float(full), float(mg.nll(cfg, params, poses, controls, g)), rtol=1e-12)


def test_control_noise_perturbs_the_training_controls_only():
    """``control_noise``: the training loss is the NLL of the batch with noise of that size on its controls, drawn
    from the step's key (the dropout mask unchanged); evaluation reads the controls as they are."""
    cfg = replace(TINY, control_noise=0.3)
    params, poses, controls, _ = make(cfg, batch=4, frames=40)
    spec = registry.spec("moglow")
    key = jax.random.PRNGKey(7)
    noise = spec.noise(cfg, key, 4, 40)
    np.testing.assert_array_equal(noise["keep"], spec.noise(TINY, key, 4, 40)["keep"])
    assert noise["controls"].shape == (4, 40, 3) and abs(float(noise["controls"].std()) - 0.3) < 0.05
    batch = {"poses": poses, "controls": controls}
    loss = spec.loss(cfg, params, batch, noise)
    expected = mg.nll(cfg, params, poses, controls + noise["controls"], pose_keep=noise["keep"])
    np.testing.assert_allclose(loss, expected, rtol=1e-6)
    assert abs(float(loss) - float(spec.loss(cfg, params, batch, {"keep": noise["keep"]}))) > 1e-4
    np.testing.assert_allclose(spec.eval_nll(cfg, params, batch), mg.nll(cfg, params, poses, controls), rtol=1e-6)
