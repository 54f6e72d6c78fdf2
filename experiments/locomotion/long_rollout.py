"""A long rollout from a trained run (MoGlow, a baseline, or the fixed-length model's `sample_long`): does it stay
finite and inside the data's range of poses?

    python experiments/locomotion/long_rollout.py --run outputs/locomotion-cpu/moglow --frames 10000 --temperature 1.0

Samples along a circle (1.2 m/s) from the mean pose and reports JSON: non-finite frames, and for every local
joint coordinate (metres, root frame) how far the rollout goes outside the training clips' [min, max] (frames
outside at all, and by more than 5 cm).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from moglow_jax.data import dataset as D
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
    poses = generate_poses(cfg, params, normaliser, controls, 1, args.temperature, 0)[0]  # (F, J, 3)
    seconds = time.perf_counter() - t0
    settings = D.FeatureSettings(cfg.fps, cfg.heading_smoothing_s, cfg.root_smoothing_s)
    real = np.concatenate([c.features.poses for c in D.load_split("train", args.data, settings)])
    lo, hi = real.min(0), real.max(0)
    finite = np.isfinite(poses).all(axis=(1, 2))
    outside = np.maximum(poses - hi, lo - poses).clip(0)
    result = {"run": args.run, "frames": args.frames, "temperature": args.temperature, "path": args.path,
              "seconds": round(seconds, 1), "nonfinite_frames": int((~finite).sum()),
              "frames_outside_data_range": int((outside > 0).any(axis=(1, 2)).sum()),
              "frames_outside_by_5cm": int((outside > 0.05).any(axis=(1, 2)).sum()),
              "largest_excursion_m": float(np.nanmax(outside)) if finite.any() else float("nan")}
    print(json.dumps(result, indent=2))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
