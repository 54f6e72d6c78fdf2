"""The recurrent conditioners: the fast LSTM cell and the hand-written LSTM backward pass against references."""

from __future__ import annotations

import functools
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax.flows.sequence_conditioners import GRU, LSTM, layers, lstm
from moglow_jax.models import moglow as mg

from .conftest import x64_context
from .helpers import perturb


def textbook_lstm_cell(p, gx, h, c):
    """PyTorch's LSTM cell written with logistic sigmoids, as the reference for the tanh-only form."""
    gates = gx + h @ p["w_hh"] + p.get("b_hh", 0.0)
    i, f, g, o = jnp.split(gates, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    return jax.nn.sigmoid(o) * jnp.tanh(c), c


def tree_max_abs_diff(a, b) -> float:
    return max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def test_lstm_cell_equals_textbook_cell():
    with x64_context():
        k = jax.random.split(jax.random.PRNGKey(0), 4)
        (p,) = LSTM(6, 1).init(k[0], 5, 0, 1, jnp.float64)["net"]
        gx = 3.0 * jax.random.normal(k[1], (4, 24), jnp.float64)  # large pre-activations: saturated gates too
        h, c = (jax.random.normal(kk, (4, 6), jnp.float64) for kk in k[2:])
        cell = lstm.lstm_cell(gx + h @ p["w_hh"] + p["b_hh"], c)[:2]
        for got, want in zip(cell, textbook_lstm_cell(p, gx, h, c)):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("layers,two_biases", [(1, True), (2, True), (2, False)])
def test_fused_lstm_backward_equals_autodiff(layers, two_biases):
    """Loss and every gradient (weights, biases, the input projection) of the hand-written backward pass
    equal plain autodiff through the scanned cells, in float64 (1e-12 relative)."""
    with x64_context():
        k = jax.random.split(jax.random.PRNGKey(1), 3)
        net = LSTM(8, layers, two_biases).init(k[0], 9, 0, 1, jnp.float64)["net"]
        gx = 2.0 * jax.random.normal(k[1], (11, 3, 32), jnp.float64)  # time-major
        target = jax.random.normal(k[2], (11, 3, 8), jnp.float64)

        @functools.partial(jax.jit, static_argnums=2)
        def loss_and_grads(net, gx, fused):
            f = lambda n, g: jnp.sum(jnp.sin(3.0 * lstm.run_layers(n, g, fused)) * target)
            return jax.value_and_grad(f, argnums=(0, 1))(net, gx)

        (l_fused, g_fused), (l_auto, g_auto) = loss_and_grads(net, gx, True), loss_and_grads(net, gx, False)
        np.testing.assert_allclose(l_fused, l_auto, rtol=1e-12)
        for a, b in zip(jax.tree_util.tree_leaves(g_fused), jax.tree_util.tree_leaves(g_auto)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(b))))


@pytest.mark.parametrize("conditioner", [LSTM(6, 2), GRU(6, 2)], ids=["lstm", "gru"])
def test_time_major_layout_is_the_transposed_same_function(conditioner):
    """``run_sequence`` with ``time_major=True`` on ``(T, batch, .)`` input gives the batch-major outputs transposed,
    for values and input gradients (the MoGlow training path uses the time-major layout)."""
    with x64_context():
        k = jax.random.split(jax.random.PRNGKey(4), 3)
        params = conditioner.init(k[0], 5, 0, 4, jnp.float64)
        params["out"] = {"w": jax.random.normal(k[0], (6, 4), jnp.float64), "b": params["out"]["b"]}
        time_major = replace(conditioner, time_major=True)
        x = jax.random.normal(k[1], (3, 9, 5), jnp.float64)
        target = jax.random.normal(k[2], (3, 9, 4), jnp.float64)
        batch_major = lambda x: jnp.sum(jnp.tanh(conditioner.run_sequence(params, x)) * target)
        swapped = lambda x: jnp.sum(jnp.tanh(jnp.swapaxes(
            time_major.run_sequence(params, jnp.swapaxes(x, 0, 1)), 0, 1)) * target)
        (va, ga), (vb, gb) = jax.value_and_grad(batch_major)(x), jax.value_and_grad(swapped)(x)
        np.testing.assert_allclose(va, vb, rtol=1e-13)
        np.testing.assert_allclose(ga, gb, rtol=1e-12, atol=1e-14)
        assert float(jnp.max(jnp.abs(ga))) > 1e-3


@pytest.mark.parametrize("lead", [(7,), (3, 5), (2, 3, 4)])
def test_projection_gradients_equal_autodiff(lead):
    """``project`` and ``project_data`` (the flattened weight gradient) against autodiff of ``x @ w``, float64;
    ``project_data`` gives ``x`` a zero cotangent, as ``stop_gradient(x) @ w`` does."""
    with x64_context():
        k = jax.random.split(jax.random.PRNGKey(5), 3)
        x = jax.random.normal(k[0], lead + (6,), jnp.float64)
        w = jax.random.normal(k[1], (6, 10), jnp.float64)
        target = jax.random.normal(k[2], lead + (10,), jnp.float64)
        loss = lambda f: jax.value_and_grad(lambda x, w: jnp.sum(jnp.sin(f(x, w)) * target), argnums=(0, 1))(x, w)
        (v, (dx, dw)), (v_ref, (dx_ref, dw_ref)) = loss(layers.project), loss(jnp.matmul)
        np.testing.assert_allclose(v, v_ref, rtol=1e-14)
        np.testing.assert_allclose(dx, dx_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(dw, dw_ref, rtol=1e-12, atol=1e-14)
        assert float(jnp.max(jnp.abs(dx_ref))) > 1e-2 and float(jnp.max(jnp.abs(dw_ref))) > 1e-2
        (v, (dx, dw)), (v_ref, (dx_ref, dw_ref)) = (loss(layers.project_data),
                                                    loss(lambda x, w: jax.lax.stop_gradient(x) @ w))
        np.testing.assert_allclose(v, v_ref, rtol=1e-14)
        np.testing.assert_allclose(dw, dw_ref, rtol=1e-12, atol=1e-14)
        assert not np.any(np.asarray(dx)) and not np.any(np.asarray(dx_ref))


def test_encode_keeps_gradients_through_the_conditioning():
    """Only the training loss treats the conditioning as data: ``encode`` (no stop_gradient) still differentiates
    through the controls and past poses, equal to plain autodiff (``fused_backward=False``)."""
    with x64_context():
        cfg = mg.MoGlowConfig(pose_dim=7, control_dim=3, tau=3, flow_steps=2, hidden=8)
        k = jax.random.split(jax.random.PRNGKey(6), 4)
        poses = jax.random.normal(k[0], (2, 10, 7), jnp.float64)
        controls = jax.random.normal(k[1], (2, 10, 3), jnp.float64)
        params = perturb(mg.init(cfg, k[2], poses, controls, dtype=jnp.float64), k[3], 0.3)
        f = lambda cfg: (lambda c: jnp.sum(jnp.sin(mg.encode(cfg, params, poses, c))))
        got = jax.grad(f(cfg))(controls)
        want = jax.grad(f(replace(cfg, fused_backward=False)))(controls)
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-13)
        assert float(jnp.max(jnp.abs(want[:, : cfg.tau + 6]))) > 1e-3


@pytest.mark.parametrize("network", ["gru", "tcn"])
def test_gru_and_tcn_moglow_keep_forward_mode(network):
    """Only the LSTM path uses hand-written reverse-mode rules: with a GRU or convolution conditioner the MoGlow
    latent still has a forward-mode Jacobian (jacfwd), equal to the reverse-mode one."""
    with x64_context():
        cfg = mg.MoGlowConfig(pose_dim=6, control_dim=2, tau=2, flow_steps=2, hidden=5, network=network)
        k = jax.random.split(jax.random.PRNGKey(7), 4)
        poses = jax.random.normal(k[0], (1, 6, 6), jnp.float64)
        controls = jax.random.normal(k[1], (1, 6, 2), jnp.float64)
        params = perturb(mg.init(cfg, k[2], poses, controls, dtype=jnp.float64), k[3], 0.3)
        f = lambda c: mg.encode(cfg, params, poses, c).reshape(-1)
        forward, reverse = jax.jacfwd(f)(controls), jax.jacrev(f)(controls)
        np.testing.assert_allclose(forward, reverse, rtol=1e-10, atol=1e-12)
        assert float(jnp.max(jnp.abs(forward))) > 1e-3
