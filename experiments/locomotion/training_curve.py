"""How the walking metrics move with training steps: one line per run, one panel per metric, the capture's value dashed.

    python experiments/locomotion/walking_eval.py --runs ~/runs/walking/main@1500 ~/runs/walking/main@4500 \
        --temperatures 1.0 --out experiments/locomotion/results/walking_curve_val.json
    python experiments/locomotion/training_curve.py experiments/locomotion/results/walking_curve_val.json \
        --out experiments/locomotion/training_curve_cpu.png

Reads the JSON files ``walking_eval.py`` writes (``FILE:LABEL`` names the line its rows belong to: two runs of one
name stay apart); rows of one temperature (``--temperature``, default 1.0) and of the same run (its name without
``@STEP``, or the label) make one line. Also prints the points as a Markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PANELS = (("controls", "stance_fraction", "stance, validation controls"),
          ("paths", "stance_fraction", "stance, four paths"),
          ("controls", "skate_fraction", "skating, validation controls"),
          ("paths", "skate_fraction", "skating, four paths"),
          ("controls", "jerk_ms3", "jerk (m/s^3), validation controls"),
          ("paths", "jerk_ms3", "jerk (m/s^3), four paths"),
          ("controls", "frechet_kinetic", "Fréchet kinetic, validation controls"),
          (None, "nll_nats_per_dim", "validation NLL (nats/dim)"))


def curve_points(files, temperature: float = 1.0) -> tuple[dict, dict]:
    """``({run: [row, ...] sorted by step}, real)`` from walking_eval JSON files (``FILE`` or ``FILE:LABEL``), rows at
    ``temperature`` only."""
    runs, real = {}, {}
    for f in files:
        path, _, label = str(f).partition(":")
        result = json.loads(Path(path).read_text())
        real = real or result["real"]
        for row in result["rows"]:
            if abs(row["temperature"] - temperature) < 1e-9:
                runs.setdefault(label or row["run"].split("@")[0], {})[row["step"]] = row
    return {name: [rows[s] for s in sorted(rows)] for name, rows in runs.items()}, real


def value(row: dict, where, key: str):
    return row[key] if where is None else row[where].get(key)


def markdown(runs: dict, real: dict) -> str:
    head = "| run | steps | " + " | ".join(title for _, _, title in PANELS) + " |"
    lines = [head, "|---" * (2 + len(PANELS)) + "|"]
    fmt = lambda v: "–" if v is None else f"{v:.3f}" if abs(v) < 10 else f"{v:.0f}"
    lines.append("| real clips | – | " + " | ".join(fmt(real.get(w, {}).get(k)) if w else "–" for w, k, _ in PANELS) + " |")
    for name, rows in runs.items():
        for r in rows:
            lines.append(f"| {name} | {r['step']} | " + " | ".join(fmt(value(r, w, k)) for w, k, _ in PANELS) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs, real = curve_points(args.files, args.temperature)
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.5))
    for ax, (where, key, title) in zip(axes.ravel(), PANELS):
        for name, rows in runs.items():
            ax.plot([r["step"] for r in rows], [value(r, where, key) for r in rows], "o-", label=name)
        if where is not None and real.get(where, {}).get(key) is not None:
            ax.axhline(real[where][key], color="k", ls="--", lw=1, label="real clips")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"walking metrics against training steps (temperature {args.temperature:g})")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(markdown(runs, real))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
