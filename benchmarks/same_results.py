"""Same parameters, same results: this tree against another checkout (float64).

    git worktree add /tmp/base <commit>
    python benchmarks/same_results.py --baseline-src /tmp/base/src --out benchmarks/results/same_results.json

For MoGlow (LSTM with one and two biases, GRU, feed-forward, both convolutions, lookahead with a global vector),
the fixed-length model and both LSTM baselines, each tree computes, in its own interpreter, from the same
parameters (made by the baseline from fixed seeds, converted to this tree's layout by the model's
``upgrade_params``): the NLL, the latents (``encode``) and a sampled rollout. The report gives the largest absolute
difference of each (the LSTM baselines in float32: their sampler had no float64 path in older trees).
Configurations use the model-setting names of this tree; ``flow_steps`` is passed to an older checkout as
``num_steps`` when it has no ``flow_steps``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import harness

ROOT = harness.ROOT

WORKER = r'''
import dataclasses, json, os, pickle, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from moglow_jax.models import moglow as mg, fixed_glow as fg, baselines as bl
out = {}
# With a parameter file from the other tree, every model runs on those parameters (converted to this tree's layout
# by the model's upgrade_params where it has one); without one, this tree makes them and writes the file.
given = pickle.load(open(sys.argv[2], "rb")) if os.path.exists(sys.argv[2]) else None
made = {}

def params_for(name, make, model):
    if given is None:
        made[name] = jax.tree_util.tree_map(np.asarray, make())
        return made[name]
    return getattr(model, "upgrade_params", lambda p: p)(jax.tree_util.tree_map(jnp.asarray, given[name]))

def fields(cls, **kw):
    names = {f.name for f in dataclasses.fields(cls)}
    if "flow_steps" in kw and "flow_steps" not in names:
        kw["num_steps"] = kw.pop("flow_steps")
    return cls(**{k: v for k, v in kw.items() if k in names})  # settings an older tree lacks: its fixed behaviour

def f64(tree):
    return jax.tree_util.tree_map(lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)

def moved(params, seed=0):
    """Every parameter moved by a fixed pseudo-random amount, away from the identity initialisation."""
    leaves, tree = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    return jax.tree_util.tree_unflatten(tree, [a + 0.1 * jax.random.normal(k, a.shape, a.dtype) for a, k in zip(leaves, keys)])

def data(key, b, n, d, c):
    k1, k2 = jax.random.split(key)
    return jax.random.normal(k1, (b, n, d), jnp.float64), jax.random.normal(k2, (b, n, c), jnp.float64)

variants = {
    "lstm": dict(), "lstm_one_bias": dict(two_biases=False), "gru": dict(network="gru"), "ff": dict(network="ff"),
    "tcn": dict(network="tcn", num_layers=3), "gtcn": dict(network="gtcn", num_layers=3),
    "lookahead_global": dict(lookahead=2, global_dim=4),
}
for name, kw in variants.items():
    try:
        cfg = fields(mg.MoGlowConfig, pose_dim=7, control_dim=3, tau=3, flow_steps=3, hidden=8, dropout=0.0, **kw)
    except ValueError:  # a conditioner the tree does not have
        continue
    poses, controls = data(jax.random.PRNGKey(0), 3, 16, 7, 3)
    g = jax.random.normal(jax.random.PRNGKey(5), (3, cfg.global_dim), jnp.float64) if cfg.global_dim else None
    make = lambda: moved(f64(mg.init(cfg, jax.random.PRNGKey(1), poses, controls, g, dtype=jnp.float64)), 2)
    params = params_for(name, make, mg)
    nll = mg.nll(cfg, params, poses, controls, g)
    z = mg.encode(cfg, params, poses, controls, g)
    x = mg.sample(cfg, params, jax.random.PRNGKey(3), controls, poses[:, :3], 0.8, 16 - 3 - cfg.lookahead, g)
    out["moglow_" + name] = {"nll": float(nll), "z": np.asarray(z).tolist(), "x": np.asarray(x).tolist()}

# The unbounded scales every tree has (the default bounded ones are newer).
cfg = fields(fg.FixedGlowConfig, pose_dim=5, control_dim=2, num_levels=3, flow_steps=2, hidden=6, window=8, scale_kind="sigmoid",
             prior_clamp=0.0)
poses, controls = data(jax.random.PRNGKey(0), 2, 8, 5, 2)
params = params_for("fixed", lambda: moved(fg.init(cfg, jax.random.PRNGKey(1), poses, controls, dtype=jnp.float64)), fg)
x = fg.sample(cfg, params, jax.random.PRNGKey(3), controls, 0.8)
out["fixed"] = {"nll": float(fg.nll(cfg, params, poses, controls)), "x": np.asarray(x).tolist()}

for output in ("gauss", "mse"):  # float32: the baselines' sampler before the change had no float64 path
  with jax.enable_x64(False):
    cfg = bl.BaselineConfig(pose_dim=4, control_dim=2, tau=3, hidden=8, dropout=0.0, output=output)
    poses, controls = (a.astype(jnp.float32) for a in data(jax.random.PRNGKey(0), 2, 12, 4, 2))
    params = params_for("lstm_" + output, lambda: moved(bl.init(cfg, jax.random.PRNGKey(1), dtype=jnp.float32)), bl)
    x = bl.sample(cfg, params, jax.random.PRNGKey(3), controls, poses[:, :3], 0.8, 9)
    out["lstm_" + output] = {"nll": float(bl.loss(cfg, params, poses, controls)), "x": np.asarray(x).tolist()}
json.dump(out, open(sys.argv[1], "w"))
if given is None:
    pickle.dump(made, open(sys.argv[2], "wb"))
'''


def run(src: str, path: Path, params: Path) -> dict:
    subprocess.run([sys.executable, "-c", WORKER, str(path), str(params)], check=True,
                   env={"PYTHONPATH": src, "PATH": "/usr/bin:/bin"})
    return json.loads(path.read_text())


def main() -> None:
    import numpy as np

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline-src", required=True)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "params.pkl"  # made by the baseline, read (and converted) by this tree
        theirs = run(args.baseline_src, Path(tmp) / "b.json", params)
        ours = run(str(ROOT / "src"), Path(tmp) / "a.json", params)
    report = {}
    for name in sorted(set(ours) | set(theirs)):
        if name not in ours or name not in theirs:
            report[name] = "only in " + ("this tree" if name in ours else "the baseline")
            continue
        report[name] = {k: float(np.max(np.abs(np.asarray(ours[name][k]) - np.asarray(theirs[name][k]))))
                        for k in ours[name]}
    harness.write(args.out, harness.result({"baseline_src": args.baseline_src, "max_abs_difference": report}))


if __name__ == "__main__":
    main()
