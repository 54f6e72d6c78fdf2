"""The sequence contract (flows/sequence.py) for every conditioner: one-frame passes equal the whole-sequence ones,
the log-determinants are the Jacobians' (float64), time-major and batch-major layouts agree, and MoGlow runs a flow
built from the library."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax import flows
from moglow_jax.flows import sequence
from moglow_jax.flows.window_conv import WindowConv
from moglow_jax.models import moglow as mg

from .conftest import x64_context
from .helpers import perturb

D, C, T, B, K = 5, 3, 6, 2, 2
CONDITIONERS = {
    "lstm": lambda **kw: flows.LSTM(6, 2, **kw),
    "gru": lambda **kw: flows.GRU(6, 2, **kw),
    "ff": lambda **kw: flows.FeedForward(6, **kw),
    "tcn": lambda **kw: flows.TemporalConv(6, 2, **kw),
    "gtcn": lambda **kw: flows.GatedTemporalConv(6, 2, **kw),
    "mlp": lambda **kw: flows.MLP(out_dim=2 * (D - D // 2), hidden=(6,)),  # per-frame (stateless)
}


def build(name: str, time_major: bool = False) -> flows.Stack:
    kw = {"time_major": time_major} if name in ("lstm", "gru", "tcn", "gtcn") else {}  # ff and mlp: any layout
    coupling = flows.AffineCoupling(D, CONDITIONERS[name](**kw), C)
    return flows.glow(D, K, coupling=coupling)


def data(dtype=jnp.float32):
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    return jax.random.normal(k1, (B, T, D), dtype), jax.random.normal(k2, (B, T, C), dtype)


def params_for(flow, x, c):
    return perturb(flow.init(jax.random.PRNGKey(1), x, c), jax.random.PRNGKey(2), 0.3)


@pytest.mark.parametrize("name", sorted(CONDITIONERS))
def test_one_frame_passes_equal_the_whole_sequence(name):
    flow = build(name)
    x, c = data()
    params = params_for(flow, x, c)
    z, log_det = jax.jit(flow.inverse)(params, x, c)
    assert z.shape == x.shape and log_det.shape == (B, T)
    inverse_step = jax.jit(lambda s, x_t, c_t: sequence.inverse_step(flow, params, s, x_t, c_t))
    forward_step = jax.jit(lambda s, z_t, c_t: sequence.forward_step(flow, params, s, z_t, c_t))
    prepared = jax.jit(lambda p, s, z_t, c_t: sequence.forward_step(flow, sequence.prepare(flow, p), s, z_t, c_t))
    state = sequence.init_state(flow, params, (B,), x.dtype)
    for t in range(T):
        z_t, ld_t, after = inverse_step(state, x[:, t], c[:, t])
        # The parameters laid out for generation give the same step (its own arrays per copy, LU inverses, split
        # weights), to float32 rounding: an explicit inverse against triangular solves (float64: test_temporal_conv).
        for a, b in zip(jax.tree_util.tree_leaves(prepared(params, state, z_t, c[:, t])),
                        jax.tree_util.tree_leaves(forward_step(state, z_t, c[:, t]))):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(z_t, z[:, t], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(ld_t, log_det[:, t], rtol=1e-4, atol=1e-5)
        x_t, ld_back, after_back = forward_step(state, z_t, c[:, t])  # inverts the step, same next state
        np.testing.assert_allclose(x_t, x[:, t], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(ld_back, -ld_t, rtol=1e-4, atol=1e-5)
        for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(after_back)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
        state = after
    x_back, ld_fwd = jax.jit(flow.forward)(params, z, c)
    np.testing.assert_allclose(x_back, x, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ld_fwd, -log_det, rtol=1e-4, atol=1e-5)
    if name != "mlp":  # the same flow reading (T, batch, D): the same numbers
        tm = build(name, time_major=True)
        z_tm, ld_tm = jax.jit(tm.inverse)(params, jnp.swapaxes(x, 0, 1), jnp.swapaxes(c, 0, 1))
        np.testing.assert_allclose(jnp.swapaxes(z_tm, 0, 1), z, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(jnp.swapaxes(ld_tm, 0, 1), log_det, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", sorted(CONDITIONERS))
def test_the_sequence_log_det_is_the_causal_jacobian(name):
    """The whole map x (T*D) -> z (T*D) of one sequence has a block lower-triangular Jacobian (frame t sees frames
    <= t only), whose log|det| is the sum of the per-frame log-determinants (float64, jax.jacrev: the fused LSTM has
    no forward-mode rule)."""
    with x64_context():
        flow = build(name)
        x, c = data(jnp.float64)
        params = params_for(flow, x, c)
        f = lambda v: flow.inverse(params, v.reshape(1, T, D), c[:1])[0].reshape(T * D)
        jac = np.asarray(jax.jacrev(f)(x[0].reshape(T * D)))
        upper = np.triu(np.ones((T, T)), 1).astype(bool).repeat(D, 0).repeat(D, 1)
        np.testing.assert_array_equal(jac[upper], 0.0)  # no frame depends on a later one
        sign, logdet = np.linalg.slogdet(jac)
        assert sign != 0
        np.testing.assert_allclose(logdet, float(jnp.sum(flow.inverse(params, x[:1], c[:1])[1])), rtol=1e-10, atol=1e-10)


def test_a_whole_window_conditioner_has_no_one_frame_pass():
    coupling = flows.AffineCoupling(D, WindowConv(4), C)
    x, c = data()
    params = coupling.init(jax.random.PRNGKey(0), x, c)
    assert coupling.inverse(params, x, c)[0].shape == x.shape
    with pytest.raises(ValueError, match="WindowConv reads whole windows"):
        coupling.inverse_step(params, coupling.init_state(params, (B,), x.dtype), x[:, 0], c[:, 0])
    with pytest.raises(ValueError, match="only the one-frame passes"):
        flows.Stack(coupling, 1).inverse(flows.Stack(coupling, 1).prepare(
            jax.tree_util.tree_map(lambda a: a[None], params)), x, c)


def test_moglow_runs_a_flow_with_another_conditioner_and_names_a_wrong_layout():
    cfg = mg.MoGlowConfig(pose_dim=D, control_dim=C, tau=2, flow_steps=K, hidden=6, dropout=0.0)
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    poses, controls = jax.random.normal(k1, (B, 9, D)), jax.random.normal(k2, (B, 9, C))
    flow = mg.flow(cfg, coupling=flows.AffineCoupling(D, flows.GRU(6, 1, time_major=True), cfg.cond_dim, "exp"))
    params = perturb(mg.init(cfg, jax.random.PRNGKey(4), poses, controls, flow=flow), jax.random.PRNGKey(5))
    scanned = mg.frame_log_likelihood(cfg, params, poses, controls, flow=flow)
    state = mg.initial_state(cfg, poses[:, :2], controls[:, :2], flow=flow)
    for t in range(2, 9):
        lp, _, state = mg.log_prob_step(cfg, params, state, poses[:, t], controls[:, t], flow=flow)
        np.testing.assert_allclose(lp, scanned[:, t - 2], rtol=1e-4, atol=1e-4)
    batch_major = mg.flow(cfg, coupling=flows.AffineCoupling(D, flows.GRU(6, 1), cfg.cond_dim))
    with pytest.raises(ValueError, match="time_major=True"):
        mg.nll(cfg, params, poses, controls, flow=batch_major)


class RunningMean:
    """A conditioner written from the contract alone (no prepare, no precompute): the output layer on the running
    mean of ``concat(inputs, context)``; its state is ``(sum, count)``."""

    time_major = True

    def init(self, key, in_dim, context_dim, out_dim, dtype=jnp.float32):
        return {"w": 0.1 * jax.random.normal(key, (in_dim + context_dim, out_dim), dtype)}

    def run_sequence(self, params, inputs, context=None):
        u = jnp.concatenate([inputs, context], -1)
        steps = jnp.arange(1, u.shape[0] + 1, dtype=u.dtype).reshape((-1,) + (1,) * (u.ndim - 1))
        return (jnp.cumsum(u, axis=0) / steps) @ params["w"]

    def zero_state(self, batch_shape, dtype=jnp.float32):
        return jnp.zeros(batch_shape + (D // 2 + mg.MoGlowConfig(pose_dim=D, control_dim=C, tau=2).cond_dim,), dtype), 0.0

    def step(self, params, state, inputs, context=None):
        total, count = state
        total, count = total + jnp.concatenate([inputs, context], -1), count + 1.0
        return (total / count) @ params["w"], (total, count)


def test_a_conditioner_from_the_contract_alone_trains_and_samples_through_the_generation_plan():
    """One new class is a conditioner: MoGlow's likelihood streams it, and the generation plan (which has nothing of
    its own to lay out) samples what the plain path samples."""
    cfg = mg.MoGlowConfig(pose_dim=D, control_dim=C, tau=2, flow_steps=K, hidden=6, dropout=0.0)
    k1, k2 = jax.random.split(jax.random.PRNGKey(6))
    poses, controls = jax.random.normal(k1, (B, 9, D)), jax.random.normal(k2, (B, 9, C))
    flow = mg.flow(cfg, coupling=flows.AffineCoupling(D, RunningMean(), cfg.cond_dim))
    params = mg.init(cfg, jax.random.PRNGKey(7), poses, controls, flow=flow)
    scanned = mg.frame_log_likelihood(cfg, params, poses, controls, flow=flow)
    state = mg.initial_state(cfg, poses[:, :2], controls[:, :2], flow=flow)
    for t in range(2, 9):
        lp, _, state = mg.log_prob_step(cfg, params, state, poses[:, t], controls[:, t], flow=flow)
        np.testing.assert_allclose(lp, scanned[:, t - 2], rtol=1e-4, atol=1e-4)
    latents = jax.random.normal(jax.random.PRNGKey(8), (B, 7, D))
    motion = mg.sample_from_latents(cfg, params, latents, controls, poses[:, :2], flow=flow)
    state = mg.initial_state(cfg, poses[:, :2], controls[:, :2], flow=flow)
    for t in range(7):
        pose, state = mg.generate_from_latent(cfg, params, state, controls[:, 2 + t], latents[:, t], False, flow=flow)
        np.testing.assert_allclose(pose, motion[:, t], rtol=1e-4, atol=1e-4)


def test_named_errors_of_prepared_parameters_and_conditioner_names():
    from moglow_jax.flows import sequence_conditioners

    with pytest.raises(ValueError, match="unknown sequence conditioner 'rnn'"):
        sequence_conditioners.network("rnn", 8)
    flow = build("gru")
    x, c = data()
    params = params_for(flow, x, c)
    prepared = flows.Stack(flow.step, K + 1).prepare(jax.tree_util.tree_map(lambda a: jnp.concatenate([a, a[:1]]),
                                                                            params))
    with pytest.raises(ValueError, match="prepared for 3 steps, the stack has num_steps=2"):
        flow.forward_step(prepared, flow.init_state(None, (B,), x.dtype), x[:, 0], c[:, 0])
    with pytest.raises(ValueError, match="only the one-frame passes"):
        flow.inverse(flow.prepare(params), x, c)
    # Parameters of another size are named when they are prepared, not inside the rollout.
    other = flows.AffineCoupling(D + 1, flow.step.bijectors[2].conditioner, C)
    with pytest.raises(ValueError, match=r"AffineCoupling.prepare \(dim=6\): parameter 'conditioner/net/0/w_ih'"):
        other.prepare(jax.tree_util.tree_map(lambda a: a[0], params["coupling"]))
    with pytest.raises(ValueError, match=r"LULinear.prepare \(dim=4\)"):
        flows.LULinear(4).prepare(jax.tree_util.tree_map(lambda a: a[0], params["linear"]))
