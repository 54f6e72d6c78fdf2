"""The held-out NLL of runs split by where a frame lies in its clip: near a clip's ends, or away from them.

    python experiments/locomotion/end_nll.py --runs ~/runs/walking/demo-base ~/runs/walking/demo-pad_ends \
        --split val --out experiments/locomotion/results/end_nll_val_demo.json

With ``root_ends="truncate"`` a clip's smoothed root lags its body near the clip's ends (the Gaussian is cut
there; ``clip_end_frames`` in the run configuration), so a run trained without those frames scores them worse.
Each run is scored on its own features, so two runs with different ``root_ends`` score the same interior frames
and differently made ends. Every clip of the split long enough
for a window (``tau`` + 70 frames) is cut into windows that cover it (the last one ending at the clip's last
frame); each scored frame counts once, as ``ends`` (within ``--end-frames`` of the clip's first or last frame) or
``interior``. Prints and writes the mean NLL (nats per dimension) of each, and of all frames, of the normalised
features and (``_raw``) of the raw ones (``Normaliser.raw_nll``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.models import moglow
from moglow_jax.runs.run_dir import load_params

FRAMES = 70  # scored frames per window


def frame_nll(cfg, params, normaliser, clips, end_frames: int) -> dict:
    m = cfg.model
    window = m.tau + m.lookahead + FRAMES
    poses, controls, where = [], [], []
    for c in clips:
        n = c.features.num_frames
        if n < window:
            continue
        x = normaliser.poses(c.features.pose_vectors()).astype(np.float32)
        u = normaliser.controls(c.features.controls).astype(np.float32)
        starts = sorted(set(list(range(0, n - window + 1, FRAMES)) + [n - window]))
        done = np.zeros(n, bool)
        for s in starts:
            scored = np.arange(s + m.tau, s + m.tau + FRAMES)
            fresh = ~done[scored]
            done[scored] = True
            poses.append(x[s : s + window])
            controls.append(u[s : s + window])
            end = np.minimum(scored, n - 1 - scored) < end_frames
            where.append(np.where(fresh, np.where(end, 1, 2), 0))  # 0: scored already, 1: ends, 2: interior
    poses = normaliser.jitter(np.stack(poses), np.random.default_rng(1234))  # as the evaluation's windows are
    score = jax.jit(lambda p, x, u: moglow.frame_log_likelihood(m, p, x, u))
    ll = np.concatenate([np.asarray(score(params, jnp.asarray(poses[i : i + 64]),
                                          jnp.asarray(np.stack(controls[i : i + 64]))))
                         for i in range(0, len(poses), 64)])
    where = np.stack(where)
    nll = -ll / m.pose_dim
    return {"windows": len(poses), "frames_ends": int((where == 1).sum()), "frames_interior": int((where == 2).sum()),
            "nll_ends": float(nll[where == 1].mean()), "nll_interior": float(nll[where == 2].mean()),
            "nll_all": float(nll[where > 0].mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--end-frames", type=int, default=12)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = {"command": " ".join(sys.argv), "split": a.split, "end_frames": a.end_frames, "rows": []}
    for run in a.runs:
        cfg, params, normaliser = load_params(run)
        if cfg.model_type != "moglow":
            sys.exit(f"end_nll: {run} is a {cfg.model_type} model; this scores MoGlow runs")
        row = {"run": run, **frame_nll(cfg, params, normaliser, D.load_split(a.split, a.data, cfg.features),
                                       a.end_frames)}
        # The same in the raw features' units, which compare between runs whose normalisers differ (root_ends).
        row.update({f"{k}_raw": normaliser.raw_nll(row[k]) for k in ("nll_ends", "nll_interior", "nll_all")})
        out["rows"].append(row)
        print(json.dumps(row), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
