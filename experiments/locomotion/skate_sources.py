"""Where a sampled walk skates: its low toe frames split by the sampled contact of the frame before and the frame itself.

    moglow-jax sample --run RUN --out DIR --path figure-eight --frames 400 --temperature 0.6 --samples 8
    python experiments/locomotion/skate_sources.py DIR/samples.npz

A toe frame pair is low when the toe is below the skating metric's contact height in both frames, and skates when
it moves faster than the skating speed horizontally (``moglow_jax.evaluation.metrics``). Prints JSON: per class of
the toe's own sampled contact ``(previous, current)`` (1 in contact), the low pairs, their share of the skating and
how often they skate, and the toe's speed quantiles in the pairs held in both frames and in the rest.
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("npz")
    ap.add_argument("--skip-frames", type=int, default=10, help="leading frames to leave out (the given start)")
    args = ap.parse_args(argv)
    z = np.load(args.npz)
    print(json.dumps(skate_sources(z["world_positions"], z["contacts"], [str(j) for j in z["joints"]], float(z["fps"]),
                                   args.skip_frames), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
