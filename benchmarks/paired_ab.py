"""Paired A/B of the MoGlow training gradient: this tree against another checkout, in one process, alternating.

    git worktree add /tmp/base <commit>
    python benchmarks/paired_ab.py --baseline-src /tmp/base/src --preset paper --set flow_steps=4 --batch 100 --pairs 8

On a shared machine whose speed drifts by up to 2x between minutes, two separate runs cannot resolve a 5%
change. Here both versions are compiled in the same process and timed call by call, in alternating order
(ABBA...), so drift hits both alike; the paired ratio (median of new/baseline per pair) is the figure to quote.
It also prints the largest difference of the loss and of every gradient between the two versions (the same
function must give the same values to float rounding; both run on the baseline's parameters, converted to this
tree's layout by ``moglow.upgrade_params``). ``--what sample`` times the compiled rollout instead (the
"loss" difference is then the largest difference of the sampled poses).

The baseline package is copied to a temporary folder as ``moglow_jax_baseline`` (its imports are relative), so
the two versions do not collide.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import shutil
import statistics
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import harness


def load_baseline(src: Path):
    """The other checkout's ``models.moglow``, imported as the package ``moglow_jax_baseline`` (a copy, so the two
    versions do not collide; its imports are relative)."""
    package = src / "moglow_jax"
    if not (package / "models" / "moglow.py").is_file():
        raise SystemExit(f"paired_ab: {package} is not a moglow_jax package (expected {package}/models/moglow.py)")
    copy = Path(tempfile.mkdtemp(prefix="moglow_baseline_")) / "moglow_jax_baseline"
    shutil.copytree(package, copy)
    spec = importlib.util.spec_from_file_location("moglow_jax_baseline", copy / "__init__.py",
                                                  submodule_search_locations=[str(copy)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["moglow_jax_baseline"] = module
    spec.loader.exec_module(module)
    return importlib.import_module("moglow_jax_baseline.models.moglow")


def op_counts(hlo_text: str) -> dict[str, int]:
    """How many of each instruction (``dot``, ``fusion``, ``while``, ...) an optimised XLA program holds."""
    import collections
    import re

    return dict(collections.Counter(re.findall(r"= \S+ ([a-z][\w-]*)\(", hlo_text)))


def parse_overrides(pairs):
    out = {}
    for item in pairs:
        key, _, value = item.partition("=")
        if not _:
            raise SystemExit(f"paired_ab: --set expects key=value, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline-src", required=True, type=Path, help="the src/ folder of the other checkout")
    p.add_argument("--preset", default="paper")
    p.add_argument("--set", action="append", default=[], help="model override key=value (hidden=128, ...)")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--frames", type=int, default=70, help="predicted frames per window")
    p.add_argument("--pairs", type=int, default=20)
    p.add_argument("--what", choices=("train", "sample"), default="train",
                   help="train: the training gradient; sample: the compiled rollout of --frames frames")
    p.add_argument("--out", type=Path, default=None, help="also write the report here (JSON)")
    args = p.parse_args()

    import jax
    import jax.numpy as jnp

    from moglow_jax.models import moglow as current

    baseline = load_baseline(args.baseline_src)
    overrides = parse_overrides(args.set)
    key = jax.random.PRNGKey(0)
    steps, outputs, first, ops = {}, {}, None, {}
    for name, m in (("baseline", baseline), ("current", current)):
        cfg = replace(m.preset(args.preset), **overrides)
        n = args.frames + cfg.tau + cfg.lookahead
        poses = jax.random.normal(key, (args.batch, n, cfg.pose_dim))
        controls = jax.random.normal(key, (args.batch, n, cfg.control_dim))
        if first is None:
            params = first = jax.jit(lambda k, m=m, cfg=cfg: m.init(cfg, k, poses, controls))(key)
        else:  # the same parameters, in this tree's layout
            params = getattr(m, "upgrade_params", lambda p: p)(first)
        if args.what == "train":
            keep = m.dropout_mask(cfg, key, args.batch, n)
            fn = jax.jit(jax.value_and_grad(lambda p, x, c, m=m, cfg=cfg, keep=keep: m.nll(cfg, p, x, c, pose_keep=keep)))
        else:
            sampler = m.make_sampler(cfg, args.frames)
            fn = lambda p, x, c, sampler=sampler, cfg=cfg: (sampler(p, key, c, x[:, : cfg.tau], 1.0), p)
        outputs[name] = jax.block_until_ready(fn(params, poses, controls))
        steps[name] = (fn, params, poses, controls)
        if args.what == "train":
            ops[name] = op_counts(fn.lower(params, poses, controls).compile().as_text())
    (loss_a, grads_a), (loss_b, grads_b) = outputs["baseline"], outputs["current"]
    grads_a = getattr(current, "upgrade_params", lambda p: p)(grads_a)
    grad_diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                    zip(jax.tree_util.tree_leaves(grads_a), jax.tree_util.tree_leaves(grads_b)))
    times = harness.alternating({name: (lambda s=steps[name]: s[0](*s[1:])) for name in ("baseline", "current")},
                                args.pairs)
    ratio = harness.paired_ratio(times["current"], times["baseline"])
    figures = {
        "what": args.what, "preset": args.preset, "overrides": args.set, "batch": args.batch,
        "frames": args.frames, "pairs": args.pairs,
        "baseline_src": str(args.baseline_src), "loss_difference": float(jnp.max(jnp.abs(loss_a - loss_b))),
        "max_gradient_difference": grad_diff,
        # Instructions of the optimised programs whose counts differ between the two versions (train only).
        "program_op_count_differences": {k: [ops["baseline"].get(k, 0), ops["current"].get(k, 0)]
                                         for k in sorted(set(ops.get("baseline", {})) | set(ops.get("current", {})))
                                         if ops["baseline"].get(k, 0) != ops["current"].get(k, 0)} if ops else None,
        "baseline_median_s": statistics.median(times["baseline"]), "current_median_s": statistics.median(times["current"]),
        "paired_ratio_median": ratio["median"], "paired_ratio_p25_p75": [ratio["p25"], ratio["p75"]],
        "baseline_s": times["baseline"], "current_s": times["current"],  # call by call, in the order of the pairs
    }
    harness.write(args.out, harness.result(figures))


if __name__ == "__main__":
    main()
