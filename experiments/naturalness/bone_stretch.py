"""Per bone: how far the raw samples' bone lengths stray from the rig's, along the validation controls.

    python experiments/naturalness/bone_stretch.py --runs ~/runs/cpu ~/runs/study/cpu_bone --clips 30 --samples 3 \
        --temperature 0.3 --out experiments/naturalness/results/bone_stretch_val.json

The samples are ``evaluate``'s (``generate_along_clips``), before anything puts them on the rig; the real row is the
same clips' capture. Each bone's 99th percentile and maximum of ``| length - rig length |`` in metres.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data.bones import bone_lengths
from moglow_jax.evaluation.evaluate import generate_along_clips, read_clips
from moglow_jax.runs.run_dir import Run, load_params


def stretch(poses: list[np.ndarray], parents, lengths, joints) -> dict:
    dev = np.concatenate([np.abs(bone_lengths(p, parents) - lengths).reshape(-1, len(joints)) for p in poses])
    return {f"{joints[parents[j]]}->{joints[j]}": {"p99_m": float(np.percentile(dev[:, j], 99)),
                                                   "max_m": float(dev[:, j].max())}
            for j in range(len(joints)) if parents[j] >= 0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--clips", type=int, default=30)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--temperature", type=float, default=0.3)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = {"command": "python " + " ".join(sys.argv), "temperature": args.temperature, "rows": {}}
    for run in args.runs:
        cfg, params, normaliser = load_params(run)
        joints, parents = Run(run).skeleton()
        lengths = Run(run).bone_lengths()
        clips = [c for c in read_clips("val", args.data, None, cfg.features, args.clips)
                 if c.features.num_frames >= cfg.model.tau + 50]
        if "real clips" not in out["rows"]:
            out["rows"]["real clips"] = stretch([c.features.poses for c in clips], parents, lengths, joints)
        generated = generate_along_clips(cfg, params, normaliser, clips, args.samples, 0, cfg.model.tau, args.temperature)
        out["rows"][Path(run).name] = stretch([p for p, _ in generated], parents, lengths, joints)
    Path(args.out).write_text(json.dumps(out, indent=1))
    names = list(out["rows"])
    print("bone".ljust(26) + "".join(f"{n[:18]:>20s}" for n in names) + "   (p99, cm)")
    for bone in out["rows"][names[0]]:
        print(bone.ljust(26) + "".join(f"{100 * out['rows'][n][bone]['p99_m']:20.2f}" for n in names))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
