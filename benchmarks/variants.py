"""Each speed variant against the plain path it replaces, paired in one process (alternating calls, ABBA...):

* ``fused_backward``: the LSTM's hand-written backward pass against autodiff, on the training gradient;
* the generation plan (``moglow.generation_plan``: the flow's parameters laid out by ``flows.sequence.prepare``)
  against the flow's ``forward_step`` on the stacked parameters, on a compiled rollout.

    python benchmarks/variants.py --preset small --batch 32 --pairs 16 --out benchmarks/results/variants_small.json

Reports, per variant, the median of the per-pair ratios variant / plain (below 1: the variant is faster) with its
quartiles, and the largest difference between the two outputs (the same function: float rounding only).
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace
from pathlib import Path

import harness


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--batch", type=int, default=32, help="training batch (windows)")
    p.add_argument("--frames", type=int, default=70, help="predicted frames per training window")
    p.add_argument("--sample-batch", type=int, default=1)
    p.add_argument("--sample-frames", type=int, default=200)
    p.add_argument("--pairs", type=int, default=16)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    import jax
    import jax.numpy as jnp

    from moglow_jax.models import moglow

    cfg = moglow.preset(args.preset)
    key = jax.random.PRNGKey(0)
    n = args.frames + cfg.tau + cfg.lookahead
    poses = jax.random.normal(key, (args.batch, n, cfg.pose_dim))
    controls = jax.random.normal(jax.random.PRNGKey(1), (args.batch, n, cfg.control_dim))
    params = jax.jit(lambda k: moglow.init(cfg, k, poses, controls))(key)
    keep = moglow.dropout_mask(cfg, key, args.batch, n)

    def gradient(c):
        fn = jax.jit(jax.value_and_grad(lambda p: moglow.nll(c, p, poses, controls, pose_keep=keep)))
        return lambda: fn(params)

    s_poses, s_controls = poses[: args.sample_batch], jnp.tile(controls[: args.sample_batch], (1, 4, 1))
    s_controls = s_controls[:, : cfg.tau + args.sample_frames + cfg.lookahead]

    def rollout(plan: bool):
        flow = None if plan else moglow.flow(cfg)  # a flow passed in takes the plain path
        fn = moglow.make_sampler(cfg, args.sample_frames, flow=flow)
        return lambda: (fn(params, key, s_controls, s_poses[:, : cfg.tau], 0.8),)

    variants = {
        "fused_backward": (gradient(cfg), gradient(replace(cfg, fused_backward=False))),
        "generation_plan": (rollout(True), rollout(False)),
    }
    report = {}
    for name, (variant, plain) in variants.items():
        a, b = jax.block_until_ready(variant()), jax.block_until_ready(plain())  # compile, and compare the outputs
        diff = max(float(jnp.max(jnp.abs(u - v))) for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
        times = harness.alternating({"variant": variant, "plain": plain}, args.pairs)
        ratio = harness.paired_ratio(times["variant"], times["plain"])
        report[name] = {"variant_median_s": statistics.median(times["variant"]),
                        "plain_median_s": statistics.median(times["plain"]), "ratio_median": ratio["median"],
                        "ratio_p25_p75": [ratio["p25"], ratio["p75"]], "max_output_difference": diff}
        print(name, json.dumps(report[name]), flush=True)
    harness.write(args.out, harness.result({
        "preset": args.preset, "batch": args.batch, "frames": args.frames, "sample_batch": args.sample_batch,
        "sample_frames": args.sample_frames, "pairs": args.pairs, "variants": report}))


if __name__ == "__main__":
    main()
