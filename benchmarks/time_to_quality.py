"""Time to quality from training runs' own logs: steps/s, frames/s, validation NLL at each validation, and the
wall time until the validation NLL first reaches a target (default -1.609 nats/dim, what the `small` preset's
LSTM reached after 4,500 steps).

    python benchmarks/time_to_quality.py --runs outputs/study/* --target -1.609 --out benchmarks/results/time_to_quality.json

Wall time is summed over the logged intervals (so pauses between a stop and a resume do not count); runs that
shared the machine with other jobs are slower than alone, which the table cannot tell: say so where you quote it.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import harness


def facts(run: Path, target: float) -> dict:
    cfg = json.loads((run / "config.json").read_text())
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    wall, last_time, last_step, rates, vals, reached = 0.0, None, 0, [], {}, None
    for r in rows:
        if "time" in r:
            if last_time is not None and r["step"] > last_step:
                wall += r["time"] - last_time
            last_time, last_step = r["time"], max(last_step, r["step"])
        if "steps_per_s" in r:
            rates.append(r["steps_per_s"])
        if "val_nll" in r:
            vals[r["step"]] = r["val_nll"]
            if reached is None and r["val_nll"] <= target:
                reached = {"step": r["step"], "wall_s": round(wall, 1)}
    steps_per_s = statistics.median(rates) if rates else None
    frames = cfg["batch_size"] * cfg["window_frames"]
    return {"run": run.name, "network": cfg["model"].get("network"), "batch_size": cfg["batch_size"],
            "window_frames": cfg["window_frames"], "steps": last_step, "train_wall_s": round(wall, 1),
            "median_steps_per_s": steps_per_s, "frames_per_s": steps_per_s * frames if steps_per_s else None,
            "val_nll": vals, "target": target, "reached": reached}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--target", type=float, default=-1.609)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    rows = [facts(Path(r), args.target) for r in args.runs]
    for r in rows:
        vals = " / ".join(f"{v:.3f}" for v in r["val_nll"].values())
        reach = (f"at most {r['reached']['wall_s'] / 60:.1f} min ({r['reached']['step']:,} steps)" if r["reached"]
                 else "not reached")
        print(f"| {r['run']} | {r['median_steps_per_s']:.2f} | {r['frames_per_s']:,.0f} | {vals} | {reach} |")
    harness.write(args.out, harness.result({"target": args.target, "runs": rows}), indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
