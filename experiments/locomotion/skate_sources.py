"""Where a sampled walk skates: its low toe frames split by the sampled contact of the frame before and the frame itself.

    moglow-jax sample --run RUN --out DIR --path figure-eight --frames 400 --temperature 0.6 --samples 8
    python experiments/locomotion/skate_sources.py DIR/samples.npz

A toe frame pair is low when the toe is below the skating metric's contact height in both frames, and skates when
it moves faster than the skating speed horizontally (``moglow_jax.evaluation.metrics``). Prints JSON: per class of
the toe's own sampled contact ``(previous, current)`` (1 in contact), the low pairs, their share of the skating and
how often they skate, and the toe's speed quantiles in the pairs held in both frames and in the rest; and the same
split by what the path's root does (standing, changing speed, walking at a steady speed).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from moglow_jax.evaluation.metrics import CONTACT_HEIGHT_M, SKATE_SPEED_MS

#: The toe joints and their contact features' columns in ``samples.npz`` (data.features.CONTACT_JOINTS order).
TOES = (("Toes_L", 1), ("Toes_R", 3))


def skate_sources(world: np.ndarray, contacts: np.ndarray, joints: list[str], fps: float, skip: int = 10) -> dict:
    """``world`` ``(S, F, J, 3)`` metres, ``contacts`` ``(S, F, 4)`` in {0, 1}; the first ``skip`` frames (the given
    start) are left out."""
    classes = {(a, b): {"low_pairs": 0, "skating": 0} for a in (1, 0) for b in (1, 0)}
    speeds = {"held in both frames": [], "the rest": []}
    for s in range(len(world)):
        for name, column in TOES:
            p = world[s, skip:, joints.index(name)]
            v = np.linalg.norm(np.diff(p[:, [0, 2]], axis=0), axis=1) * fps
            low = (p[1:, 1] < CONTACT_HEIGHT_M) & (p[:-1, 1] < CONTACT_HEIGHT_M)
            c = contacts[s, skip:, column] > 0.5
            prev, cur = c[:-1], c[1:]
            for (a, b), counts in classes.items():
                pick = low & (prev == a) & (cur == b)
                counts["low_pairs"] += int(pick.sum())
                counts["skating"] += int((pick & (v > SKATE_SPEED_MS)).sum())
            speeds["held in both frames"].append(v[low & prev & cur])
            speeds["the rest"].append(v[low & ~(prev & cur)])
    low = sum(c["low_pairs"] for c in classes.values())
    skating = sum(c["skating"] for c in classes.values())
    out = {"low_pairs": low, "skate_fraction": skating / max(low, 1), "by_contact_previous_current": {}}
    for (a, b), c in classes.items():
        out["by_contact_previous_current"][f"{a}{b}"] = {
            "low_pairs": c["low_pairs"], "share_of_low_pairs": c["low_pairs"] / max(low, 1),
            "share_of_skating": c["skating"] / max(skating, 1), "skate_fraction": c["skating"] / max(c["low_pairs"], 1)}
    for key, v in speeds.items():
        v = np.concatenate(v)
        out[f"speed_quantiles_ms_{key.replace(' ', '_')}"] = dict(zip(("50", "75", "90", "95"),
                                                                     np.quantile(v, [0.5, 0.75, 0.9, 0.95]).tolist()))
    return out


#: Root speed (m/s) below which the character stands, and root acceleration (m/s^2) above which it is changing speed.
STANDING_MS, CHANGING_MS2 = 0.1, 0.3


def root_phases(root: np.ndarray, fps: float) -> np.ndarray:
    """Per frame pair of a root path ``(F, 3)``: ``standing``, ``changing speed`` or ``walking`` (at a steady speed)."""
    speed = np.linalg.norm(np.diff(root[:, :2], axis=0), axis=1) * fps
    accel = np.abs(np.diff(np.concatenate([speed[:1], speed]))) * fps
    return np.where(speed < STANDING_MS, "standing", np.where(accel > CHANGING_MS2, "changing speed", "walking"))


def skating_by_phase(world: np.ndarray, contacts: np.ndarray, joints: list[str], fps: float, root: np.ndarray,
                     skip: int = 10) -> dict:
    """The low toe pairs and how often they skate, split by :func:`root_phases` of the path (all samples share it);
    ``held_skate_fraction``: the same for the pairs whose sampled contact is set in both frames."""
    phases = root_phases(root[skip:], fps)
    names = ("standing", "changing speed", "walking")
    counts = {phase: dict.fromkeys(("low", "skating", "held", "held_skating"), 0) for phase in names}
    for s in range(len(world)):
        for name, column in TOES:
            p = world[s, skip:, joints.index(name)]
            fast = np.linalg.norm(np.diff(p[:, [0, 2]], axis=0), axis=1) * fps > SKATE_SPEED_MS
            low = (p[1:, 1] < CONTACT_HEIGHT_M) & (p[:-1, 1] < CONTACT_HEIGHT_M)
            held = low & (contacts[s, skip + 1 :, column] > 0.5) & (contacts[s, skip:-1, column] > 0.5)
            for phase in names:
                here = phases == phase
                for key, pick in (("low", low), ("skating", low & fast), ("held", held), ("held_skating", held & fast)):
                    counts[phase][key] += int((pick & here).sum())
    return {phase: {"frames": int((phases == phase).sum()), "low_pairs": c["low"],
                    "skate_fraction": c["skating"] / max(c["low"], 1), "skating_pairs": c["skating"],
                    "held_skate_fraction": c["held_skating"] / max(c["held"], 1)} for phase, c in counts.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("npz")
    ap.add_argument("--skip-frames", type=int, default=10, help="leading frames to leave out (the given start)")
    args = ap.parse_args(argv)
    z = np.load(args.npz)
    joints, fps = [str(j) for j in z["joints"]], float(z["fps"])
    out = skate_sources(z["world_positions"], z["contacts"], joints, fps, args.skip_frames)
    out["by_root_phase"] = skating_by_phase(z["world_positions"], z["contacts"], joints, fps, z["root"], args.skip_frames)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
