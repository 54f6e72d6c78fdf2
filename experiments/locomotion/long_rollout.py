"""A long rollout from a trained run (MoGlow, a baseline, or the fixed-length model's `sample_long`): does it stay
finite and inside the data's range of poses?

    python experiments/locomotion/long_rollout.py --run outputs/locomotion-cpu/moglow --frames 10000 --temperature 1.0

Samples along a circle (1.2 m/s) from the mean pose and reports JSON: non-finite frames, and for every local
joint coordinate (metres, root frame) how far the rollout goes outside the training clips' [min, max] (frames
outside at all, and by more than 5 cm).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from report import outside, report, training_pose_range

from moglow_jax.runs import load_params
from moglow_jax.synthesis import paths
from moglow_jax.synthesis.generate import generate_poses


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--path", default="circle")
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg, params, normaliser = load_params(args.run)
    total = args.frames + getattr(cfg.model, "tau", 0) + getattr(cfg.model, "lookahead", 0)
    _, controls = paths.make_path(args.path, total, cfg.fps, 1.2, None)
    t0 = time.perf_counter()
    poses = generate_poses(cfg, params, normaliser, controls, 1, args.temperature, 0)[0][0]  # (F, J, 3)
    seconds = time.perf_counter() - t0
    lo, hi = training_pose_range(cfg, args.data)
    finite = np.isfinite(poses).all(axis=(1, 2))
    excursion = outside(poses, lo, hi)
    result = {"run": args.run, "frames": args.frames, "temperature": args.temperature, "path": args.path,
              "seconds": round(seconds, 1), "nonfinite_frames": int((~finite).sum()),
              "frames_outside_data_range": int((excursion > 0).any(axis=(1, 2)).sum()),
              "frames_outside_by_5cm": int((excursion > 0.05).any(axis=(1, 2)).sum()),
              "largest_excursion_m": float(np.nanmax(excursion)) if finite.any() else float("nan")}
    report(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
