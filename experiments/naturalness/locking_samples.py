"""Skating of samples along the validation controls: rigid only, with the offline locking of ``sample`` and with the
online (causal) locking of the live page.

    python experiments/naturalness/locking_samples.py --run ~/runs/cpu --clips 30 --samples 3 \
        --temperatures 0.3 1.0 --out experiments/naturalness/results/locking_samples_val.json

The samples are ``evaluate``'s (``generate_along_clips``: each clip's own controls, its first tau frames as the
start), put on the rig's bone lengths; skating, stance and jerk as ``evaluate`` measures them (``motion_metrics``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data import bones
from moglow_jax.data.features import place_poses
from moglow_jax.evaluation.evaluate import generate_along_clips, motion_metrics, read_clips
from moglow_jax.live.online_locking import OnlineFootLock
from moglow_jax.runs.run_dir import Run, load_params
from moglow_jax.synthesis.foot_locking import lock_feet


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--clips", type=int, default=30)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--temperatures", nargs="+", type=float, default=[0.3, 1.0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    cfg, params, normaliser = load_params(args.run)
    joints, parents = Run(args.run).skeleton()
    lengths = Run(args.run).bone_lengths()
    tau = cfg.model.tau
    clips = [c for c in read_clips("val", args.data, None, cfg.features, args.clips) if c.features.num_frames >= tau + 50]
    toes = [joints.index(n) for n in ("Toes_L", "Toes_R")]
    rows = []
    for temperature in args.temperatures:
        kinds = {"rigid": [], "offline locking": [], "online locking": []}
        for clip, (poses, contacts) in zip(clips, generate_along_clips(cfg, params, normaliser, clips, args.samples, 0,
                                                                       tau, temperature)):
            root = clip.features.root[tau : tau + poses.shape[1]]
            for s in range(poses.shape[0]):
                world = place_poses(bones.make_rigid(poses[s], parents, lengths, bones.leg_chains(joints)), root)
                kinds["rigid"].append(world)
                kinds["offline locking"].append(lock_feet(world, joints, cfg.fps, contacts[s])[0])
                lock = OnlineFootLock(joints, parents, cfg.fps)
                kinds["online locking"].append(np.array([lock(w, c)[0] for w, c in zip(world, contacts[s])]))
        for kind, worlds in kinds.items():
            rows.append({"temperature": temperature, "frames": kind, **motion_metrics(worlds, cfg.fps, toes)})
            print(f"T {temperature:g}  {kind:16s} skating {rows[-1]['skate_fraction']:.3f}  "
                  f"stance {rows[-1]['stance_fraction']:.3f}", flush=True)
    Path(args.out).write_text(json.dumps({"command": "python " + " ".join(sys.argv), "run": args.run,
                                          "clips": len(clips), "samples": args.samples, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
