"""Settings study on the validation split: every run directory given, at every temperature given, scored with
``moglow-jax evaluate``'s metrics; one JSON and one markdown table of rows (run, training steps and wall time,
temperature, NLL and motion metrics), next to the real clips' row.

    python experiments/locomotion/study.py --runs outputs/study/* --temperatures 0.6 0.8 1.0 \\
        --out experiments/locomotion/results/study_val

The test split is not used here: it is for the final table only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from moglow_jax.evaluation.evaluate import evaluate_runs


def run_facts(run: Path) -> dict:
    """Steps trained, training wall time (s, summed over the logged intervals) and the last validation NLL."""
    steps, wall, val, last_time = 0, 0.0, None, None
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        if "val_nll" in row:
            val = row["val_nll"]
        if "time" in row:
            if last_time is not None and row["step"] > steps:
                wall += row["time"] - last_time
            last_time = row["time"]
            steps = max(steps, row["step"])
    cfg = json.loads((run / "config.json").read_text())
    m = cfg["model"]
    settings = {k: m.get(k) for k in ("network", "flow_steps", "hidden", "num_layers", "dropout", "tau")}
    settings["flow_steps"] = m.get("flow_steps", m.get("num_steps"))  # older runs saved it as num_steps
    settings.update({k: cfg.get(k) for k in ("batch_size", "window_frames", "peak_lr", "warmup")})
    return {"steps": steps, "train_wall_s": round(wall, 1), "last_val_nll": val, "settings": settings}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--temperatures", nargs="+", type=float, default=[1.0])
    ap.add_argument("--split", default="val")
    ap.add_argument("--max-clips", type=int, default=0)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # The commit of the code that runs (the package's own checkout, which PYTHONPATH may point elsewhere).
    package = Path(evaluate_runs.__code__.co_filename).parent
    commit = subprocess.run(["git", "-C", str(package), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    rows, real = [], None
    for run in map(Path, args.runs):
        facts = run_facts(run)
        for t in args.temperatures:
            summary = evaluate_runs([run], out / "scratch", args.split, args.data, None, args.samples, args.max_clips,
                                    0, t)["summary"]
            table = summary["table"]
            real = table["real data"]
            (name, row), = [(k, v) for k, v in table.items() if k != "real data"]
            rows.append({"run": run.name, "temperature": t, **facts, **row})
            print(json.dumps(rows[-1]), file=sys.stderr)
    result = {"split": args.split, "commit": commit, "command": " ".join(sys.argv), "real": real, "rows": rows}
    (out / "study.json").write_text(json.dumps(result, indent=2))
    cols = ["nll_nats_per_dim", "skate_fraction", "contact_speed_ms", "jerk_ms3", "diversity_m", "frechet_kinetic"]
    lines = ["| run | steps | train min | T | val NLL | skating | contact m/s | jerk | diversity | FKD | non-finite |",
             "|---|---|---|---|---|---|---|---|---|---|---|",
             f"| real data | | | | | {real['skate_fraction']:.3f} | {real['contact_speed_ms']:.3f} | "
             f"{real['jerk_ms3']:.1f} | {real.get('diversity_m') or float('nan'):.3f} (similar controls) | | |"]
    for r in rows:
        vals = " | ".join("–" if r.get(c) is None else f"{r[c]:.3f}" if c != "jerk_ms3" and c != "frechet_kinetic"
                          else f"{r[c]:.1f}" for c in cols)
        lines.append(f"| {r['run']} | {r['steps']} | {r['train_wall_s'] / 60:.1f} | {r['temperature']} | {vals} | "
                     f"{r['nonfinite_samples']} / {r['samples_total']} |")
    (out / "study.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if len(args.temperatures) > 1:
        plot_temperature(result, out / "temperature.png")
    return 0


def plot_temperature(result: dict, path: Path) -> None:
    """Each motion metric against the sampling temperature, one line per run, the real clips dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("skate_fraction", "skating fraction"), ("jerk_ms3", "jerk (m/s³)"), ("diversity_m", "diversity (m)"),
              ("frechet_kinetic", "Fréchet kinetic")]
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.4))
    for ax, (key, label) in zip(axes, panels):
        for run in dict.fromkeys(r["run"] for r in result["rows"]):
            rows = [r for r in result["rows"] if r["run"] == run]
            ax.plot([r["temperature"] for r in rows], [r[key] for r in rows], marker="o", label=run)
        if result["real"].get(key) is not None:
            ax.axhline(result["real"][key], color="k", linestyle="--", label="real data")
        ax.set_xlabel("temperature")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
