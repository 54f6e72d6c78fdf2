"""The walking study's rows: each run scored on the validation split's controls and along the four synthetic paths.

    python experiments/locomotion/walking_eval.py --runs ~/runs/walking/demo-base ~/runs/walking/demo-dropout \
        --temperatures 0.8 1.0 --out experiments/locomotion/results/walking_study_val.json
    python experiments/locomotion/walking_eval.py --runs ~/runs/walking/main@4500 ...    # a run at a kept step

Per run and temperature: ``moglow-jax evaluate`` on ``--clips`` validation clips (``--samples`` each, from their
first real poses) and ``evaluate --paths`` along straight, circle, figure-eight and stop-and-go at walking speed
(from the mean pose, or ``--start real``), without the long rollouts. Prints and writes one row each: the NLL and,
along the controls and along the paths (mean over the four), stance fraction, skating, contact speed, jerk and
the Fréchet kinetic distance, raw and after foot locking, next to the real clips' values.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from moglow_jax.evaluation.evaluate import evaluate_runs
from moglow_jax.evaluation.paths import evaluate_paths
from moglow_jax.runs import Run, load_params

KEYS = ("stance_fraction", "skate_fraction", "contact_speed_ms", "jerk_ms3", "frechet_kinetic", "skate_fraction_locked",
        "contact_speed_ms_locked", "root_shift_max_m")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--temperatures", nargs="+", type=float, default=[1.0])
    ap.add_argument("--clips", type=int, default=20)
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--start", choices=("mean", "real"), default="mean")
    ap.add_argument("--split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    rows, real = [], {}
    for run in args.runs:
        cfg, _, _ = load_params(run)
        step = max((r["step"] for r in Run(run).metrics() if "step" in r), default=0)
        for t in args.temperatures:
            with tempfile.TemporaryDirectory() as tmp:
                split = evaluate_runs([run], tmp, args.split, args.data, samples=args.samples, max_clips=args.clips,
                                      temperature=t)["summary"]
                paths = evaluate_paths([run], tmp, frames=args.frames, samples=args.samples, temperature=t,
                                       rollout_frames=0, data_dir=args.data, split=args.split, start=args.start,
                                       speeds={"walk": 1.2})
            model = next(v for k, v in split["table"].items() if k != "real data")
            real = {"controls": {k: split["table"]["real data"].get(k) for k in KEYS}, "paths": paths["real"]["walk"]}
            row = {"run": Path(run).name, "step": step, "temperature": t, "nll_nats_per_dim": model["nll_nats_per_dim"],
                   "pose_dim": cfg.model.pose_dim, "controls": {k: model.get(k) for k in KEYS},
                   "paths": {k: float(np.nanmean([r.get(k, np.nan) for r in paths["rows"]])) for k in KEYS},
                   "per_path": {r["path"]: {k: r.get(k) for k in KEYS} for r in paths["rows"]}}
            rows.append(row)
            print(json.dumps({"run": row["run"], "T": t, "nll": row["nll_nats_per_dim"],
                              "controls_stance": row["controls"]["stance_fraction"],
                              "paths_stance": row["paths"]["stance_fraction"]}), flush=True)
    shown = sys.argv[1:] if argv is None else argv
    result = {"command": "python experiments/locomotion/walking_eval.py " + " ".join(shown), "commit": commit,
              "split": args.split, "clips": args.clips, "samples": args.samples, "path_frames": args.frames,
              "start": args.start, "real": real, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    return 0



def table(files) -> str:
    """Markdown rows of the study (one per run and temperature) from the JSON files this script wrote."""
    keys = [("stance_fraction", "stance"), ("skate_fraction", "skating"), ("contact_speed_ms", "contact m/s"),
            ("jerk_ms3", "jerk"), ("frechet_kinetic", "FKD"), ("skate_fraction_locked", "skating locked"),
            ("contact_speed_ms_locked", "contact m/s locked")]
    head = "| run | steps | T | NLL (nats/dim) | " + " | ".join(f"controls: {b}" for _, b in keys[:5]) + " | " + \
        " | ".join(f"paths: {b}" for _, b in keys) + " |"
    lines, real = [head, "|---" * (4 + 5 + len(keys)) + "|"], None
    fmt = lambda v: "–" if v is None or v != v else f"{v:.3f}"
    for f in files:
        result = json.loads(Path(f).read_text())
        real = real or result["real"]
        for r in result["rows"]:
            lines.append(f"| {r['run']} | {r['step']} | {r['temperature']} | {fmt(r['nll_nats_per_dim'])} | "
                         + " | ".join(fmt(r["controls"].get(k)) for k, _ in keys[:5]) + " | "
                         + " | ".join(fmt(r["paths"].get(k)) for k, _ in keys) + " |")
    if real:
        lines.insert(2, "| real clips | – | – | – | " + " | ".join(fmt(real["controls"].get(k)) for k, _ in keys[:5]) + " | "
                     + " | ".join(fmt(real["paths"].get(k)) for k, _ in keys[:4]) + " | – | – | – |")
    return "\n".join(lines)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--table"]:  # walking_eval.py --table FILE...: the README's rows
        print(table(sys.argv[2:]))
        raise SystemExit(0)
    raise SystemExit(main())
