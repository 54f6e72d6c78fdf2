"""What the Fréchet kinetic distance along the validation controls measures in a run: which term, which joints.

    python experiments/locomotion/kinetic_gap.py --runs ~/runs/walking/main-carry_level@4500 \
        ~/runs/walking/main-carry_level@12000 --temperature 0.2 --out experiments/locomotion/results/kinetic_gap_....json

The same clips, samples and seed as ``walking_eval.py`` (``moglow-jax evaluate`` on 20 validation clips, 2 samples
each, the first sample of each clip scored). Each clip's kinetic vector (``metrics.kinetic_features``: per joint the
mean kinetic energy ``0.5 |v|^2`` and the mean acceleration magnitude) is compared with the real clip's. Reported
per run: the distance and its two terms (``|mu_real - mu_sampled|^2``, and the covariances' part); per joint the
sampled over real ratio of the mean kinetic energy and the mean acceleration over the clips, and each joint's
share of the mean term.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data.features import place_poses
from moglow_jax.evaluation import metrics as M
from moglow_jax.evaluation.evaluate import MIN_SCORED_FRAMES, generate_along_clips
from moglow_jax.runs.run_dir import load_params


def gap(real: np.ndarray, sampled: np.ndarray, joints: list[str]) -> dict:
    """``real``, ``sampled``: kinetic vectors ``(clips, 2J)``."""
    total = M.frechet_distance(real, sampled)
    mean_term = ((real.mean(0) - sampled.mean(0)) ** 2)
    j = len(joints)
    per_joint = {name: {"kinetic_energy_ratio": float(sampled[:, i].mean() / real[:, i].mean()),
                        "acceleration_ratio": float(sampled[:, j + i].mean() / real[:, j + i].mean()),
                        "share_of_mean_term": float((mean_term[i] + mean_term[j + i]) / mean_term.sum())}
                 for i, name in enumerate(joints)}
    return {"frechet_kinetic": total, "mean_term": float(mean_term.sum()), "covariance_term": total - float(mean_term.sum()),
            "per_joint": per_joint}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, help="run folders (RUN@STEP allowed)")
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--clips", type=int, default=20)
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = {"command": " ".join(sys.argv), "split": a.split, "clips": a.clips, "temperature": a.temperature, "runs": {}}
    for run in a.runs:
        cfg, params, normaliser = load_params(run)
        tau = cfg.model.tau
        clips = [c for c in D.load_split(a.split, a.data, cfg.features, max_clips=a.clips)
                 if c.features.num_frames >= tau + MIN_SCORED_FRAMES]
        joints = list(clips[0].features.skeleton.pose_joints)
        real = np.stack([M.kinetic_features(place_poses(c.features.poses[tau:], c.features.root[tau:]), cfg.fps)
                         for c in clips])
        generated = generate_along_clips(cfg, params, normaliser, clips, a.samples, a.seed, tau, a.temperature)
        sampled = np.stack([M.kinetic_features(place_poses(poses[0], c.features.root[tau:]), cfg.fps)
                            for c, (poses, _) in zip(clips, generated)])
        row = gap(real, sampled, joints)
        out["runs"][run] = row
        top = sorted(row["per_joint"].items(), key=lambda kv: -kv[1]["share_of_mean_term"])[:4]
        print(json.dumps({run: {"frechet": round(row["frechet_kinetic"], 1), "mean_term": round(row["mean_term"], 1),
                                "top": {k: [round(v["share_of_mean_term"], 2), round(v["kinetic_energy_ratio"], 2),
                                            round(v["acceleration_ratio"], 2)] for k, v in top}}}), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
