"""The flow kit's cost in MoGlow: spline couplings and a Student-t base against the affine coupling and the
Gaussian, on the training gradient and a batch-1 rollout, timed call by call in one process (ABBA...).

    python benchmarks/flow_kit.py --preset demo --pairs 10 --out benchmarks/results/flow_kit_demo.json
    python benchmarks/flow_kit.py --preset cpu --pairs 6 --out benchmarks/results/flow_kit_cpu.json

Per configuration: the median time of the training gradient (``--batch`` windows of ``--frames`` predicted
frames) and of a ``--sample-frames`` rollout at batch 1, and the median of the per-pair ratios to the affine,
Gaussian configuration (the preset itself).
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from pathlib import Path

import harness

CONFIGS = {
    "affine, normal": {},
    "spline (8 bins on [-4, 4]), normal": {"transformer": "spline", "spline_bins": 8, "spline_bound": 4.0},
    "affine, Student-t (df 3)": {"base": "student_t", "base_df": 3.0},
    "affine, Student-t (df 10)": {"base": "student_t", "base_df": 10.0},
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="demo")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--frames", type=int, default=70)
    p.add_argument("--sample-frames", type=int, default=200)
    p.add_argument("--pairs", type=int, default=10)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    import jax
    import jax.numpy as jnp

    from moglow_jax.models import moglow

    base = moglow.preset(args.preset, pose_dim=67)
    key = jax.random.PRNGKey(0)
    n = args.frames + base.tau
    poses = jax.random.normal(key, (args.batch, n, base.pose_dim))
    controls = jax.random.normal(jax.random.PRNGKey(1), (args.batch, n, base.control_dim))
    s_controls = jnp.tile(controls[:1], (1, 1 + (args.sample_frames + base.tau) // n, 1))[:, : args.sample_frames + base.tau]
    train, sample = {}, {}
    for name, settings in CONFIGS.items():
        cfg = replace(base, **settings)
        params = jax.jit(lambda k, cfg=cfg: moglow.init(cfg, k, poses, controls))(key)
        grad = jax.jit(jax.value_and_grad(lambda q, cfg=cfg: moglow.nll(cfg, q, poses, controls)))
        sampler = moglow.make_sampler(cfg, args.sample_frames)
        train[name] = lambda grad=grad, params=params: grad(params)
        sample[name] = lambda sampler=sampler, params=params: sampler(params, key, s_controls, poses[:1, : base.tau], 1.0)
    figures = {"preset": args.preset, "batch": args.batch, "frames": args.frames, "sample_frames": args.sample_frames,
               "pairs": args.pairs}
    reference = next(iter(CONFIGS))
    for what, timers in (("train_gradient", train), ("sample_batch1", sample)):
        times = harness.alternating(timers, args.pairs, warmup=1)
        figures[what] = {name: {"median_s": statistics.median(ts),
                                "ratio_to_affine_normal": harness.paired_ratio(ts, times[reference])}
                         for name, ts in times.items()}
    harness.write(args.out, harness.result(figures))


if __name__ == "__main__":
    main()
