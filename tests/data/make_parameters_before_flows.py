"""Writes parameters_before_flows.pkl: small MoGlow (LSTM, gated TCN) and fixed-length models in the parameter layout
of the version before the models were composed from moglow_jax.flows, with what that version computed from them
(fresh parameters from key 0, NLL, latents, samples; float64). Run it against that version (commit c0946de):

    git worktree add /tmp/before c0946de
    PYTHONPATH=/tmp/before/src python tests/data/make_parameters_before_flows.py
"""
import pickle
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from moglow_jax.models import fixed_glow as fg
from moglow_jax.models import moglow as mg

jax.config.update("jax_enable_x64", True)

out = {}
k = jax.random.PRNGKey(0)


def moved(params, seed=0):
    leaves, tree = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    return jax.tree_util.tree_unflatten(tree, [a + 0.1 * jax.random.normal(k, a.shape, a.dtype) for a, k in zip(leaves, keys)])


np_tree = lambda t: jax.tree_util.tree_map(np.asarray, t)
for net in ("lstm", "gtcn"):
    cfg = mg.MoGlowConfig(pose_dim=5, control_dim=2, tau=2, flow_steps=2, hidden=4, num_layers=2, dropout=0.0, network=net)
    poses = jax.random.normal(jax.random.PRNGKey(1), (2, 9, 5), jnp.float64)
    controls = jax.random.normal(jax.random.PRNGKey(2), (2, 9, 2), jnp.float64)
    fresh = mg.init(cfg, k, poses, controls, dtype=jnp.float64)
    params = moved(fresh)
    out["moglow_" + net] = dict(
        config=cfg.to_dict(), init=np_tree(fresh), params=np_tree(params), poses=np.asarray(poses), controls=np.asarray(controls),
        nll=float(mg.nll(cfg, params, poses, controls)), z=np.asarray(mg.encode(cfg, params, poses, controls)),
        sample=np.asarray(mg.sample(cfg, params, jax.random.PRNGKey(3), controls, poses[:, :2], 0.8, 7)))
cfg = fg.FixedGlowConfig(pose_dim=5, control_dim=2, num_levels=2, flow_steps=2, hidden=4, window=8)
poses = jax.random.normal(jax.random.PRNGKey(1), (2, 8, 5), jnp.float64)
controls = jax.random.normal(jax.random.PRNGKey(2), (2, 8, 2), jnp.float64)
fresh = fg.init(cfg, k, poses, controls, dtype=jnp.float64)
params = moved(fresh)
out["fixed"] = dict(
    config=cfg.to_dict(), init=np_tree(fresh), params=np_tree(params), poses=np.asarray(poses), controls=np.asarray(controls),
    nll=float(fg.nll(cfg, params, poses, controls)),
    sample=np.asarray(fg.sample(cfg, params, jax.random.PRNGKey(3), controls, 0.8)))
pickle.dump(out, open(Path(__file__).with_name("parameters_before_flows.pkl"), "wb"))
