"""How much a style-conditioned model reads its style vector: the likelihood of each style's windows given every style.

    python experiments/style/vector_use.py --run ~/runs/style/cpu-style --split val \
        --out experiments/style/results/vector_use_val_cpu.json

For the split's non-overlapping windows (the evaluation's: 10 frames of context, then 64 scored), grouped by their
clip's style, the mean NLL (nats per dimension) given each of the seven one-hot style vectors: a 7 x 7 matrix, rows
the windows' true style, columns the vector given. A model that uses the vector scores each row best on its diagonal;
``gain`` (per row: the mean NLL given the other six styles minus the NLL given the true one) is how much the vector
tells the model beyond the poses it has already seen, and ``rank`` is where the true style's column ranks in its row
(1: best). A model whose past poses already reveal the style gains little, whatever its samples look like.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data import sampler as S
from moglow_jax.evaluation.evaluate import NLL_FRAMES
from moglow_jax.evaluation.likelihood import evaluate_windows, make_eval
from moglow_jax.evaluation.style_eval import is_style_conditioned
from moglow_jax.models import registry
from moglow_jax.runs import load_params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="a style-conditioned run (RUN@STEP allowed)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    cfg, params, normaliser = load_params(args.run)
    if not is_style_conditioned(cfg):
        raise SystemExit(f"vector_use: {args.run} is not style-conditioned (train with --set condition_on_style=true)")
    frames = registry.spec(cfg.model_type).context_frames(cfg.model) + NLL_FRAMES
    clips = [c for c in D.load_split(args.split, args.data, cfg.features) if c.style in D.STYLES]
    windows = S.all_windows(clips, normaliser, frames)
    eval_fn = make_eval(cfg)
    nll = np.full((len(D.STYLES), len(D.STYLES)), np.nan)
    counts = []
    for i in range(len(D.STYLES)):
        rows = np.flatnonzero(windows["style"] == i)
        counts.append(int(len(rows)))
        if not len(rows):
            continue
        group = {k: v[rows] for k, v in windows.items()}
        for j in range(len(D.STYLES)):
            nll[i, j] = evaluate_windows(cfg, params, {**group, "style": np.full(len(rows), j)}, eval_fn=eval_fn)
    per_style = {}
    for i, style in enumerate(D.STYLES):
        if counts[i]:
            others = np.delete(nll[i], i)
            per_style[style] = {"windows": counts[i], "nll_true": float(nll[i, i]), "nll_others_mean": float(others.mean()),
                                "gain": float(others.mean() - nll[i, i]),
                                "rank": int(1 + np.sum(nll[i] < nll[i, i]))}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = {"command": "python " + " ".join([sys.argv[0], *sys.argv[1:]]), "commit": commit, "run": args.run,
           "split": args.split, "styles": list(D.STYLES), "nll_given": nll.tolist(), "per_style": per_style,
           "mean_gain": float(np.mean([r["gain"] for r in per_style.values()])),
           "true_style_best": int(sum(r["rank"] == 1 for r in per_style.values()))}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    for style, r in per_style.items():
        print(f"{style:10s} windows {r['windows']:4d}  NLL true {r['nll_true']:.3f}  others {r['nll_others_mean']:.3f}  "
              f"gain {r['gain']:+.3f}  rank {r['rank']}")
    print(f"mean gain {out['mean_gain']:+.4f} nats/dim; the true style scores best in {out['true_style_best']} of "
          f"{len(per_style)} styles")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
