"""Where and when a long rollout leaves the data's range of poses: the frames of a 10,000-frame rollout more than
5 cm outside the training clips' [min, max] of local joint positions, per 1,000-frame block and per joint.

    python experiments/locomotion/rollout_drift.py --run ~/runs/walking/main-carry_either@4500 \
        --paths circle figure-eight --speeds 1.2 2.6 --temperatures 0.3 0.6 1.0 --out drift.json
    python experiments/locomotion/rollout_drift.py --run ... --paths circle --speeds 2.6 --radii 3 4 6 10 \
        --temperatures 0.6 --frames 3000      # how the drift depends on the turn's sharpness

Each rollout starts as `moglow-jax evaluate --paths` starts its long rollout (the first real walk or run of the
split, ``--start real``) and follows the same path, so the counts agree with its ``rollout_frames_outside_5cm`` at
the same seed and temperature.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np
from report import report

from moglow_jax.data import dataset as D
from moglow_jax.data.features import controls_from_root
from moglow_jax.evaluation.paths import EXCURSION_M, SPEEDS, _rollout, _starts, outside, pose_range
from moglow_jax.runs import load_params
from moglow_jax.synthesis import paths as P

BLOCK = 1000
SHOWN = ("path", "radius_m", "speed_ms", "heading_rate_max_rad_s", "temperature", "fraction_outside_5cm",
         "first_frame_outside")


def path_controls(cfg, route: str, speed: float, frames: int, radius: float | None):
    """The path's controls as `evaluate --paths` makes them, or a circle or figure-eight of ``radius`` metres."""
    if radius is None:
        return P.make_path(route, frames, cfg.fps, speed, None, cfg.root_sigma_s, cfg.heading_sigma_s)[1]
    if route not in ("circle", "figure-eight"):
        raise ValueError(f"--radius applies to the circle and the figure-eight, not {route!r}")
    root = P.smooth_root(P.BUILT_IN[route](frames, cfg.fps, speed, radius), cfg.fps, cfg.root_sigma_s,
                         cfg.heading_sigma_s)
    return controls_from_root(root)


def drift(cfg, params, normaliser, route: str, speed: float, frames: int, x0, temperature: float, seed: int,
          lo, hi, joints: list[str], radius: float | None = None) -> dict:
    m = cfg.model
    controls = path_controls(cfg, route, speed, frames + m.tau + m.lookahead, radius)
    poses = _rollout(cfg, params, normaliser, controls[None], x0, temperature, seed + 1)[0][0]  # (F, J, 3)
    excursion = outside(poses, lo, hi)  # (F, J, 3) metres
    far = (excursion > EXCURSION_M).any(axis=2)  # (F, J)
    frame_far = far.any(axis=1)
    per_joint = far.sum(axis=0)
    worst = np.argsort(per_joint)[::-1][:5]
    axis_far = (excursion > EXCURSION_M).sum(axis=(0, 1))  # frames x joints outside along x, y, z
    return {"path": route, "radius_m": radius, "speed_ms": speed, "temperature": temperature, "frames": int(len(poses)),
            "heading_rate_max_rad_s": float(np.abs(controls[m.tau :, 2]).max() * cfg.fps),
            "nonfinite_frames": int((~np.isfinite(poses).all(axis=(1, 2))).sum()),
            "frames_outside_5cm": int(frame_far.sum()), "fraction_outside_5cm": float(frame_far.mean()),
            "first_frame_outside": int(np.argmax(frame_far)) if frame_far.any() else None,
            "fraction_outside_per_block": [float(frame_far[s : s + BLOCK].mean()) for s in range(0, len(poses), BLOCK)],
            "joints_most_outside": {joints[j]: int(per_joint[j]) for j in worst if per_joint[j]},
            "outside_along_xyz": [int(a) for a in axis_far],
            "largest_excursion_m": float(np.nanmax(excursion))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--paths", nargs="+", default=["circle"])
    ap.add_argument("--speeds", nargs="+", type=float, default=[SPEEDS["walk"], SPEEDS["run"]])
    ap.add_argument("--temperatures", nargs="+", type=float, default=[1.0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--split", default="val")
    ap.add_argument("--radii", nargs="+", type=float, default=[None],
                    help="circle / figure-eight radii in metres (default: the built-in paths as evaluate draws them)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg, params, normaliser = load_params(args.run)
    clips = D.load_split(args.split, args.data, cfg.features)
    joints = list(clips[0].features.skeleton.pose_joints)
    lo, hi = pose_range(cfg, args.data)
    rows = []
    for speed in args.speeds:
        content = "run" if speed >= SPEEDS["run"] else "walk"
        x0, _ = _starts(cfg, normaliser, clips, content, 1, "real")  # one start: the first clip, as before
        for route in args.paths:
            for radius in args.radii:
                for t in args.temperatures:
                    t0 = time.perf_counter()
                    row = drift(cfg, params, normaliser, route, speed, args.frames, x0, t, args.seed, lo, hi, joints,
                                radius)
                    row["seconds"] = round(time.perf_counter() - t0, 1)
                    rows.append(row)
                    print({k: row[k] for k in SHOWN}, flush=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    result = {"command": "python experiments/locomotion/rollout_drift.py " + " ".join(argv or sys.argv[1:]),
              "commit": commit, "run": args.run, "split": args.split, "excursion_m": EXCURSION_M, "rows": rows}
    report(result, args.out, shown=[{k: r[k] for k in (*SHOWN, "joints_most_outside")} for r in rows])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
