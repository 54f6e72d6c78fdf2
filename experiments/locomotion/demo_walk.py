"""The demo's walk, measured over several samples: for each run and temperature, the demo's sampling command
(figure-eight, 400 frames, from the run's walking start) with ``--samples N``, scored by ``motion_check.py``
against a split's real walks (raw and foot-locked).

    python experiments/locomotion/demo_walk.py --runs ~/runs/walking/demo-base ~/runs/walking/demo-planted_half \
        --temperatures 0.3 0.6 --samples 8 --out experiments/locomotion/results/demo_walk_planted_factor.json

Writes JSON: per run and temperature, the mean of each metric over the samples, its ratio to the real walks, and
every sample's figures; plus the command, the commit and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np
from motion_check import METRICS, check

from moglow_jax.cli import main as cli


def summary(rows: list[dict], real: dict) -> dict:
    """The mean over the samples of each metric, and that mean's ratio to the real walks'."""
    mean = {k: float(np.mean([r[k] for r in rows])) for k in METRICS}
    return {"mean": mean, "ratio_to_real": {k: mean[k] / real[k] for k in METRICS},
            "min_ratio": {k: min(r[k] for r in rows) / real[k] for k in METRICS},
            "max_ratio": {k: max(r[k] for r in rows) / real[k] for k in METRICS}, "per_sample": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--temperatures", nargs="+", type=float, default=[0.3])
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--path", default="figure-eight")
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--real-split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, JAX backend {jax.default_backend()}"
    result = {"command": "python experiments/locomotion/demo_walk.py " + " ".join(argv or sys.argv[1:]),
              "commit": commit, "machine": machine, "runs": {}}
    for run in args.runs:
        for t in args.temperatures:
            with tempfile.TemporaryDirectory() as tmp:
                code = cli(["sample", "--run", run, "--out", tmp, "--path", args.path, "--frames", str(args.frames),
                            "--temperature", str(t), "--samples", str(args.samples)])
                if code:
                    return code
                checked = check(str(Path(tmp) / "samples.npz"), args.real_split, args.data)
            real = checked["real_walks"]
            result["real_walks"] = {k: real[k] for k in METRICS}
            entry = {}
            for motion in ("world_positions", "world_positions_locked"):
                rows = [r for r in checked["samples"] if r["motion"] == motion]
                if rows:
                    entry[motion] = summary(rows, real)
            result["runs"][f"{Path(run).name} T{t:g}"] = entry
            ratios = entry["world_positions"]["ratio_to_real"]
            print(f"{Path(run).name} T{t:g}: stance {ratios['stance_fraction']:.2f}x, skating "
                  f"{ratios['skate_fraction']:.2f}x, jerk {ratios['jerk_ms3']:.2f}x real", flush=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
