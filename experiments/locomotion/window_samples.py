"""Many fixed-length samples along the test split's own controls: how many are not finite, how far the rest go.

    python experiments/locomotion/window_samples.py --run outputs/locomotion-cpu/fixed --samples 1000 --temperature 1.0

Cuts every test clip's controls into non-overlapping windows of the model's length, cycles through them until
``--samples`` windows, samples each once (one key) and reports JSON: non-finite samples, the largest absolute
local joint coordinate of the finite ones (metres, root frame), and how many leave the training clips'
[min, max] of every local joint coordinate (at all, and by more than 5 cm), and by how much.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from report import outside, report, training_pose_range

from moglow_jax.data import dataset as D
from moglow_jax.models import registry
from moglow_jax.runs import load_params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--split", default="test")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg, params, normaliser = load_params(args.run)
    spec, m = registry.spec(cfg.model_type), cfg.model
    if spec.autoregressive:
        raise SystemExit(f"{args.run} is an autoregressive model ({cfg.model_type}); use long_rollout.py")
    settings = cfg.features
    windows = [normaliser.controls(c.features.controls[s : s + m.window])
               for c in D.load_split(args.split, args.data, settings)
               for s in range(0, c.features.num_frames - m.window + 1, m.window)]
    controls = jnp.asarray(np.stack([windows[i % len(windows)] for i in range(args.samples)]), jnp.float32)
    t0 = time.perf_counter()
    x = np.asarray(spec.sample_long(m, params, jax.random.PRNGKey(args.seed), controls, args.temperature))
    seconds = time.perf_counter() - t0
    poses, _ = normaliser.joints_and_contacts(x.astype(np.float64))
    lo, hi = training_pose_range(cfg, args.data)
    finite = np.isfinite(poses).all(axis=(1, 2, 3))
    excursion = outside(poses[finite], lo, hi)
    result = {"run": args.run, "split": args.split, "windows_of_the_split": len(windows), "samples": args.samples,
              "frames_per_sample": m.window, "temperature": args.temperature, "seconds": round(seconds, 1),
              "nonfinite_samples": int((~finite).sum()),
              "largest_abs_coordinate_m": float(np.abs(poses[finite]).max()) if finite.any() else float("nan"),
              "samples_outside_data_range": int((excursion > 0).any(axis=(1, 2, 3)).sum()),
              "samples_outside_by_5cm": int((excursion > 0.05).any(axis=(1, 2, 3)).sum()),
              "median_sample_excursion_m": float(np.median(excursion.max(axis=(1, 2, 3)))) if finite.any() else float("nan"),
              "largest_excursion_m": float(excursion.max()) if finite.any() else float("nan"),
              "model": m.to_dict() if hasattr(m, "to_dict") else None}
    report(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
