"""Motion metrics of a sampled walk (``samples.npz`` from ``moglow-jax sample``) next to the real clips'.

    python experiments/locomotion/motion_check.py outputs/demo/sample/samples.npz --real-split val

Prints JSON: frames, non-finite frames, the foot-skating fraction, contact speed and jerk of every sample
(metrics as in ``moglow_jax.evaluation.metrics``), and the real clips' figures from the chosen split.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data.features import place_poses
from moglow_jax.evaluation import metrics as M


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("npz")
    ap.add_argument("--real-split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--skip-frames", type=int, default=10, help="leading frames to leave out (the initial state)")
    args = ap.parse_args(argv)
    z = np.load(args.npz)
    joints = [str(j) for j in z["joints"]]
    toes = [joints.index("Toes_L"), joints.index("Toes_R")]
    fps = float(z["fps"])
    rows = []
    for world in z["world_positions"]:
        finite = np.isfinite(world).all(axis=(1, 2))
        w = world[args.skip_frames:]
        row = {"frames": int(len(world)), "nonfinite_frames": int((~finite).sum())}
        if finite.all():
            row.update({k: v for k, v in M.foot_skating(w, fps, toes).items()})
            row["jerk_ms3"] = M.jerk(w, fps)
        rows.append(row)
    clips = D.load_split(args.real_split, args.data)
    real = [place_poses(c.features.poses, c.features.root) for c in clips]
    sk = [M.foot_skating(w, fps, toes) for w in real]
    pairs = sum(s["contact_pairs"] for s in sk)
    real_row = {"skate_fraction": sum(s["skate_fraction"] * s["contact_pairs"] for s in sk if s["contact_pairs"]) / pairs,
                "jerk_ms3": float(np.mean([M.jerk(w, fps) for w in real]))}
    out = {"samples": rows, "real": real_row,
           "skate_ratio_to_real": [r.get("skate_fraction", float("nan")) / real_row["skate_fraction"] for r in rows]}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
