"""Where a sampled walk's jerk comes from: per joint group, and for the toes per phase of the sampled contact.

    moglow-jax sample --run RUN --out DIR --path circle --frames 400 --temperature 0.2 --samples 8 --render-frames 0
    python experiments/locomotion/jerk_sources.py DIR/samples.npz [DIR2/samples.npz ...] --split val \
        --out experiments/locomotion/results/jerk_sources_....json

Jerk as the evaluation measures it (``moglow_jax.evaluation.metrics.jerk_magnitudes``: the mean magnitude of the third finite
difference of world positions, m/s^3), of the raw samples (``world_positions``, the given start frames left out),
next to the split's real walks (contents ``walk`` and ``walk-turn-*``, placed on their own root paths):

- per joint group (legs, trunk, arms), the group's mean jerk and its share of the whole body's;
- for the toes, the jerk of each frame triple split by the toe's sampled contact over those frames: held in all
  (planted), none (swing), or changing (a landing or a lift); the real walks split by their labelled contacts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data.features import CONTACT_JOINTS, place_poses
from moglow_jax.evaluation import metrics as M
from moglow_jax.evaluation.paths import CONTENT

TOES = ("Toes_L", "Toes_R")


def sources(worlds: list[np.ndarray], contacts: list[np.ndarray], joints: list[str], fps: float) -> dict:
    """``worlds``: ``(F, J, 3)`` each; ``contacts``: ``(F, 4)`` each in :data:`CONTACT_JOINTS` order."""
    per_clip = [M.jerk_magnitudes(w, fps) for w in worlds]
    per_joint = np.concatenate(per_clip)
    body = float(per_joint.mean())
    out = {"frames": int(len(per_joint)), "jerk_ms3": body, "groups": {}, "toes": {}}
    for group, cols in M.joint_group_indices(joints).items():
        g = float(per_joint[:, cols].mean())
        out["groups"][group] = {"jerk_ms3": g, "share": g * len(cols) / (body * len(joints))}
    phases = {"planted": [], "swing": [], "changing": []}
    for j, c in zip(per_clip, contacts):
        for toe in TOES:
            held = c[:, CONTACT_JOINTS.index(toe)] > 0.5
            window = np.stack([held[i : len(held) - 3 + i] for i in range(4)])  # the four frames of each triple
            column = j[:, joints.index(toe)]
            phases["planted"].append(column[window.all(0)])
            phases["swing"].append(column[~window.any(0)])
            phases["changing"].append(column[window.any(0) & ~window.all(0)])
    phases = {k: np.concatenate(v) for k, v in phases.items()}
    frames = sum(len(v) for v in phases.values())
    total = sum(float(v.sum()) for v in phases.values())
    for phase, v in phases.items():
        out["toes"][phase] = {"share_of_frames": len(v) / max(frames, 1),
                              "jerk_ms3": float(v.mean()) if len(v) else float("nan"),
                              "share_of_jerk": float(v.sum()) / max(total, 1e-12)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("npz", nargs="+", help="samples.npz files of `moglow-jax sample`")
    ap.add_argument("--split", default="val", help="the split whose real walks are the reference")
    ap.add_argument("--data", default=None)
    ap.add_argument("--skip-frames", type=int, default=10, help="leading frames to leave out (the given start)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    clips = [c for c in D.load_split(a.split, a.data) if c.content in CONTENT["walk"]]
    if not clips:
        sys.exit(f"jerk_sources: no walks in the {a.split} split")
    joints = list(clips[0].features.skeleton.pose_joints)
    fps = clips[0].features.fps
    real = sources([place_poses(c.features.poses, c.features.root) for c in clips],
                   [c.features.contacts for c in clips], joints, fps)
    out = {"command": " ".join(sys.argv), "split": a.split, "real_walks": len(clips), "real": real, "samples": {}}
    for path in a.npz:
        with np.load(path) as z:
            world, contacts = z["world_positions"][:, a.skip_frames :], z["contacts"][:, a.skip_frames :]
            names = [str(n) for n in z["joints"]] if "joints" in z.files else joints
        if names != joints:
            sys.exit(f"jerk_sources: {path} has joints {names}, the data {joints}")
        row = sources(list(world), list(contacts), joints, fps)
        row["jerk_over_real"] = row["jerk_ms3"] / real["jerk_ms3"]
        for group, g in row["groups"].items():
            g["over_real"] = g["jerk_ms3"] / real["groups"][group]["jerk_ms3"]
        for phase, p in row["toes"].items():
            p["over_real"] = p["jerk_ms3"] / real["toes"][phase]["jerk_ms3"]
        out["samples"][path] = row
        print(json.dumps({path: {"jerk_over_real": round(row["jerk_over_real"], 2),
                                 **{g: round(v["over_real"], 2) for g, v in row["groups"].items()},
                                 **{f"toes {k}": round(v["over_real"], 2) for k, v in row["toes"].items()}}}), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
