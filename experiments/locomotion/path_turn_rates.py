"""Turn rates of the training clips against those of the built-in paths, at walking and running speeds.

    python experiments/locomotion/path_turn_rates.py --data ../shared/data/bandai-locomotion

Prints JSON: per content of the train split, quantiles of the speed (m/s) and turn rate (|dtheta/dt|, rad/s) over
the frames that move (faster than 0.3 m/s); per built-in path and speed, the median and maximum turn rate of its
smoothed controls. The built-in curves' bound (``synthesis.paths.TURN_RATE_RAD_S``) was set from these.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.evaluation.paths import SPEEDS
from moglow_jax.synthesis import paths as P


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="the data folder (default: $MOGLOW_DATA or ../shared/data/...)")
    ap.add_argument("--fps", type=float, default=20.0)
    args = ap.parse_args()
    clips = D.load_split("train", args.data)
    out = {"data": {}, "paths": {}}
    for content in sorted({c.content for c in clips}):
        c = np.concatenate([k.features.controls for k in clips if k.content == content])
        speed, turn = np.hypot(c[:, 0], c[:, 1]) * args.fps, np.abs(c[:, 2]) * args.fps
        moving = speed > 0.3
        q = (50, 90, 99)
        out["data"][content] = {
            "speed_ms": dict(zip(("p50", "p90", "p99"), np.percentile(speed[moving], q).round(3).tolist())),
            "turn_rad_s": dict(zip(("p50", "p90", "p99"), np.percentile(turn[moving], q).round(3).tolist()))
            | {"max": round(float(turn[moving].max()), 3)}}
    for speed in SPEEDS.values():
        for name in sorted(P.BUILT_IN):
            _, controls = P.make_path(name, 1200, args.fps, speed)
            turn = np.abs(controls[:, 2]) * args.fps
            out["paths"][f"{name}, {speed} m/s"] = {"median": round(float(np.median(turn)), 3),
                                                    "max": round(float(turn.max()), 3)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
