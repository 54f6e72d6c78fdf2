"""Motion metrics of a sampled walk (``samples.npz`` from ``moglow-jax sample``: raw and foot-locked) next to the
real walks' (walk and turn clips of a split).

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
from moglow_jax.evaluation.evaluate import motion_metrics

METRICS = ("stance_fraction", "skate_fraction", "contact_speed_ms", "jerk_ms3")


def check(npz: str, real_split: str = "val", data: str | None = None, skip_frames: int = 10) -> dict:
    """The metrics of every sample in ``npz`` (raw and locked), the real walks' and their ratios."""
    z = np.load(npz)
    joints = [str(j) for j in z["joints"]]
    toes = [joints.index("Toes_L"), joints.index("Toes_R")]
    fps = float(z["fps"])
    rows = []
    for key in ("world_positions", "world_positions_locked"):
        if key not in z:
            continue
        for world in z[key]:
            finite = np.isfinite(world).all(axis=(1, 2))
            row = {"motion": key, "frames": int(len(world)), "nonfinite_frames": int((~finite).sum())}
            if finite.all():
                row.update(motion_metrics([world[skip_frames:]], fps, toes))
            rows.append(row)
    clips = [c for c in D.load_split(real_split, data) if c.content != "run"]
    real = motion_metrics([place_poses(c.features.poses, c.features.root) for c in clips], fps, toes)
    ratio = lambda r, k: r.get(k, float("nan")) / real[k]
    return {"npz": npz, "samples": rows, "real_walks": real,
            "ratio_to_real": [{"motion": r["motion"], **{k: ratio(r, k) for k in METRICS}} for r in rows]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("npz")
    ap.add_argument("--real-split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--skip-frames", type=int, default=10, help="leading frames to leave out (the initial state)")
    args = ap.parse_args(argv)
    print(json.dumps(check(args.npz, args.real_split, args.data, args.skip_frames), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
