"""The style control of style-conditioned runs at several temperatures, scored by one judge: one JSON, one table.

    python experiments/style/style_eval.py --runs ~/runs/style/cpu-style --judge ~/runs/style/judge-poses \
        --split val --temperatures 1.0 0.8 --out experiments/style/results/style_val_cpu_poses_judge.json

Per run and temperature the rows of ``moglow-jax evaluate --judge`` (``evaluation/style_eval.py``: the judge on the
split's real clips, on samples along those clips' controls, on samples along the straight and circle paths, per
style, with the motion metrics), plus each row's ``mean_ratio``: the mean over the seven styles of the smaller of
its two ratios (samples / real, along the controls and along the paths), the figure a temperature is chosen by on
the validation split. With several ``--style-strengths`` on a split other than test, also each style's strength
with the highest smaller ratio (``best_per_style``), to be passed as one per-style strength to the test run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from moglow_jax.evaluation.style_eval import evaluate_style, style_table


def mean_ratio(row: dict) -> float:
    return float(np.mean([min(r["ratio_controls"], r["ratio_paths"]) for r in row["per_style"].values()]))


def strength_text(strength: dict) -> str:
    values = set(strength.values())
    return f"{values.pop():g}" if len(values) == 1 else ",".join(f"{k}={v:g}" for k, v in strength.items())


def best_per_style(rows: list[dict]) -> dict:
    """Per run and temperature, each style's strength with the highest smaller ratio among the rows (ties: the
    weaker strength), with that ratio: ``{"RUN T": {style: {"style_strength", "smaller_ratio"}}}``."""
    out = {}
    for r in rows:
        key = f"{r['run']} T {r['temperature']}"
        best = out.setdefault(key, {})
        for style, v in r["per_style"].items():
            k, ratio = r["style_strength"][style], min(v["ratio_controls"], v["ratio_paths"])
            if style not in best or (ratio, -k) > (best[style]["smaller_ratio"], -best[style]["style_strength"]):
                best[style] = {"style_strength": k, "smaller_ratio": ratio}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, help="style-conditioned run directories (RUN@STEP allowed)")
    ap.add_argument("--judge", required=True, help="a judge's folder (`moglow-jax judge`)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--temperatures", nargs="+", type=float, default=[1.0])
    ap.add_argument("--samples", type=int, default=2, help="samples per clip's controls")
    ap.add_argument("--path-samples", type=int, default=8, help="samples per style along each path")
    ap.add_argument("--max-clips", type=int, default=0)
    ap.add_argument("--start", choices=("style", "walk", "mean"), default="style",
                    help="where the path samples start: a walk of the requested style, the run's one walk, the mean pose")
    ap.add_argument("--path-speed", choices=("walk", "style"), default="walk",
                    help="the paths at 1.2 m/s for every style, or each at its style's median walking speed in the split")
    ap.add_argument("--data", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--style-strengths", nargs="+", default=["1"],
                    help="request strengths to score (synthesis/styles.py: 1 the request, above 1 exaggerated), each one "
                         "number for every style or one per style: elderly=6,active=1")
    ap.add_argument("--out", required=True, help="the JSON file to write")
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    rows = []
    for t in args.temperatures:
        for k in args.style_strengths:
            with tempfile.TemporaryDirectory() as tmp:
                summary = evaluate_style(args.runs, tmp, args.judge, args.split, args.data, args.samples, args.max_clips,
                                         args.seed, t, start=args.start, path_samples=args.path_samples,
                                         path_speed=args.path_speed, style_strength=k)
            for row in summary["rows"]:
                row["mean_ratio"] = mean_ratio(row)
                rows.append(row)
    # Ties (a few path samples per style) go to the higher accuracy along the captured controls.
    best = max(rows, key=lambda r: (r["mean_ratio"], r["along_controls"]["accuracy"]))
    out = {"command": "python " + " ".join([sys.argv[0], *sys.argv[1:]]), "commit": commit, "split": args.split,
           "judge": args.judge, "rows": rows, "best": {"run": best["run"], "temperature": best["temperature"],
                                                         "style_strength": best["style_strength"],
                                                         "mean_ratio": best["mean_ratio"]},
           "best_per_style": best_per_style(rows) if args.split != "test" else None}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(style_table(rows))
    for r in rows:
        print(f"{r['run']} T {r['temperature']} strength {strength_text(r['style_strength'])}: "
              f"mean ratio {r['mean_ratio']:.3f}")
    if len(args.style_strengths) > 1 and args.split != "test":  # strengths are chosen on validation, not on test
        for key, per_style in out["best_per_style"].items():
            spec = strength_text({k: v["style_strength"] for k, v in per_style.items()})
            print(f"{key}: each style's best strength {spec} (mean smaller ratio "
                  f"{np.mean([v['smaller_ratio'] for v in per_style.values()]):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
