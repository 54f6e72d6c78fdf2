"""The temporal-convolution conditioner: parallel training pass, streaming buffers and sampler agree in float64,
the receptive field is what the docstring says, and gradients match finite differences."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax.flows import FROZEN_KEYS
from moglow_jax.flows.sequence_conditioners import GatedTemporalConv, TemporalConv
from moglow_jax.flows.sequence_conditioners import temporal_conv as tc
from moglow_jax.models import moglow as mg

from .conftest import x64_context
from .helpers import perturb

# Three blocks (dilations 1, 2, 4, receptive field 8) over 14 predicted frames: the deepest buffer wraps.
CFG = mg.MoGlowConfig(pose_dim=6, control_dim=2, tau=2, flow_steps=2, hidden=5, num_layers=3, network="tcn",
                      dropout=0.0)
FRAMES = 16


GATED = replace(CFG, network="gtcn")


def make64(cfg=CFG, seed=0, scale=0.3):
    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    poses = jax.random.normal(k[0], (2, FRAMES, cfg.pose_dim), jnp.float64)
    controls = jax.random.normal(k[1], (2, FRAMES, cfg.control_dim), jnp.float64)
    params = perturb(mg.init(cfg, k[2], poses, controls, dtype=jnp.float64), k[3], scale)
    return params, poses, controls


@pytest.mark.parametrize("cfg", [CFG, GATED], ids=["tcn", "gtcn"])
def test_parallel_training_pass_equals_streaming_in_float64(cfg):
    with x64_context():
        params, poses, controls = make64(cfg)
        scanned = mg.frame_log_likelihood(cfg, params, poses, controls)
        state = mg.initial_state(cfg, poses[:, : cfg.tau], controls[:, : cfg.tau])
        assert state.conditioner["coupling"].shape == (cfg.flow_steps, tc.buffer_frames(cfg.num_layers), 2, cfg.hidden)
        streamed = []
        for t in range(cfg.tau, FRAMES):
            lp, _, state = mg.log_prob_step(cfg, params, state, poses[:, t], controls[:, t])
            streamed.append(lp)
        np.testing.assert_allclose(scanned, jnp.stack(streamed, 1), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("cfg", [CFG, GATED], ids=["tcn", "gtcn"])
def test_compiled_sampler_equals_streaming_steps_and_encodes_back_in_float64(cfg):
    with x64_context():
        params, poses, controls = make64(cfg, seed=1, scale=0.05)  # a rollout of a strongly perturbed model diverges
        n = FRAMES - cfg.tau
        key = jax.random.PRNGKey(3)
        sampled = mg.make_sampler(cfg, n)(params, key, controls, poses[:, : cfg.tau], 0.5)
        state = mg.initial_state(cfg, poses[:, : cfg.tau], controls[:, : cfg.tau])
        stepped = []
        for i, k in enumerate(jax.random.split(key, n)):
            pose, state = mg.step(cfg, params, state, controls[:, cfg.tau + i], k, 0.5)
            stepped.append(pose)
        np.testing.assert_allclose(sampled, jnp.stack(stepped, 1), rtol=1e-10, atol=1e-10)
        latents = mg.encode(cfg, params, jnp.concatenate([poses[:, : cfg.tau], sampled], 1), controls)
        decoded = mg.sample_from_latents(cfg, params, latents, controls, poses[:, : cfg.tau])
        np.testing.assert_allclose(decoded, sampled, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("gated", [False, True], ids=["tcn", "gtcn"])
@pytest.mark.parametrize("layers", [1, 3])
def test_receptive_field(layers, gated):
    """Output t depends on inputs t - 2^L + 1 .. t and on nothing earlier or later."""
    with x64_context():
        hidden, frames = 4, 12
        conv = (GatedTemporalConv if gated else TemporalConv)(hidden, layers, time_major=True)
        params = conv.init(jax.random.PRNGKey(layers), 3, 0, 2, jnp.float64)
        params["out"] = {"w": jnp.ones_like(params["out"]["w"]), "b": params["out"]["b"]}  # every unit reaches the output
        g = jax.random.normal(jax.random.PRNGKey(9), (frames, 1, 3), jnp.float64)
        if not gated:  # every ReLU active (positive inputs and weights, large biases): a zero derivative means no path
            params["net"] = [{k: jnp.abs(v) + 0.1 for k, v in p.items()} for p in params["net"]]
            g = 0.5 + jnp.abs(g)
        jac = jax.jacfwd(lambda g: conv.run_sequence(params, g)[:, 0].sum(-1))(g)[..., 0, :]
        seen = np.abs(np.asarray(jac)).sum(-1) > 0  # seen[t, s]: output t depends on input s
        rf = tc.receptive_field(layers)
        want = np.array([[t - rf < s <= t for s in range(frames)] for t in range(frames)])
        np.testing.assert_array_equal(seen, want)


@pytest.mark.parametrize("cfg", [CFG, GATED], ids=["tcn", "gtcn"])
def test_nll_gradient_matches_finite_differences(cfg):
    with x64_context():
        params, poses, controls = make64(cfg, seed=2)
        loss = lambda p: mg.nll(cfg, p, poses, controls)
        grads = jax.grad(loss)(params)
        leaves, treedef = jax.tree_util.tree_flatten(params)
        g_leaves = jax.tree_util.tree_leaves(grads)
        paths = [{getattr(k, "key", None) for k in path} for path, _ in jax.tree_util.tree_flatten_with_path(params)[0]]
        trainable = [i for i, names in enumerate(paths) if not names & FROZEN_KEYS]
        rng = np.random.default_rng(0)
        for i in rng.choice(trainable, 6, replace=False):  # a few leaves, one direction each
            direction = jnp.asarray(rng.normal(size=leaves[i].shape))
            eps = 1e-6
            shifted = lambda s: jax.tree_util.tree_unflatten(treedef, [l + s * direction if j == i else l
                                                                       for j, l in enumerate(leaves)])
            fd = (loss(shifted(eps)) - loss(shifted(-eps))) / (2 * eps)
            np.testing.assert_allclose(float(jnp.sum(g_leaves[i] * direction)), float(fd), rtol=1e-6, atol=1e-9)
