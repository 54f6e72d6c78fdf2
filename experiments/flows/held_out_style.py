"""Generalisation to a style never seen in training: NLL on that style's clips against the trained styles' clips.

    python experiments/flows/held_out_style.py --runs ~/runs/kit/demo-held_out-affine ~/runs/kit/demo-held_out-spline \
        --style elderly --split val --out experiments/flows/results/held_out_style_val.json

Each run must have been trained with ``--set held_out_styles=<style>``. Per run: the mean NLL (nats per dimension,
the last 64 frames of non-overlapping windows, as ``moglow-jax evaluate`` scores them) over the split's clips of
the held-out style and over its clips of the other styles, and the gap between the two.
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
from moglow_jax.evaluation.likelihood import evaluate_windows
from moglow_jax.models import registry
from moglow_jax.runs import load_params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--style", required=True, choices=D.STYLES)
    ap.add_argument("--split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    files = D.split_files(args.data, args.split)
    held = [f for f in files if D.labels(f)["style"] == args.style]
    seen = [f for f in files if D.labels(f)["style"] != args.style]
    rows = []
    for run in args.runs:
        cfg, params, normaliser = load_params(run)
        if args.style not in cfg.held_out:
            raise SystemExit(f"held_out_style: {run} was trained with held_out_styles={cfg.held_out_styles!r}, "
                             f"not holding out {args.style!r}")
        spec = registry.spec(cfg.model_type)
        frames = spec.context_frames(cfg.model) + NLL_FRAMES
        row = {"run": Path(run).name, "transformer": cfg.model.transformer, "base": cfg.model.base,
               "base_df": cfg.model.base_df}
        for name, group in (("held_out", held), ("trained_styles", seen)):
            windows = S.all_windows(D.load_clips(group, cfg.features), normaliser, frames)
            row[f"nll_{name}"] = evaluate_windows(cfg, params, windows)
            row[f"windows_{name}"] = int(len(windows["poses"]))
        row["gap"] = row["nll_held_out"] - row["nll_trained_styles"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"command": "python " + " ".join([sys.argv[0], *sys.argv[1:]]), "commit": commit, "split": args.split,
           "style": args.style, "clips_held_out": len(held), "clips_trained_styles": len(seen), "rows": rows}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"mean gap over the runs: {np.mean([r['gap'] for r in rows]):.3f} nats/dim")
    return 0


if __name__ == "__main__":
    sys.exit(main())
