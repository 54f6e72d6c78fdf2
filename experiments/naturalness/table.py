"""One table from `table.sh`'s evaluations: the judge's AUCs beside the motion metrics, per model and temperature.

    python experiments/naturalness/table.py ~/runs/naturalness/test/T0.3 ~/runs/naturalness/test/T1.0 \
        --out experiments/naturalness/results/table_test

Each argument is an `evaluate --naturalness` output folder (``metrics.json`` and ``naturalness/naturalness.json``).
Writes ``OUT.json`` (the rows) and ``OUT.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from moglow_jax.evaluation.naturalness import ASPECTS, ratio_distance

METRICS = (("stance_fraction", "stance"), ("skate_fraction", "skating"), ("skate_fraction_locked", "skating, taken away"),
           ("jerk_ms3", "jerk"), ("diversity_m", "spread (m)"), ("bone_dev_p99_m", "bone p99 (m)"),
           ("nll_nats_per_dim", "NLL"))


def rows_of(folder: Path) -> list[dict]:
    metrics = json.loads((folder / "metrics.json").read_text())
    judged = json.loads((folder / "naturalness" / "naturalness.json").read_text())
    t = metrics["temperature"]
    out = []
    for name, row in judged["rows"].items():
        base = name.removesuffix(", delivered")
        m = metrics["table"].get(base, metrics["table"]["real data"] if name.startswith("real") else {})
        out.append({"motion": name, "temperature": None if name.startswith("real") else t,
                    "auc": {k: v["auc"] for k, v in row["auc"].items()},
                    "auc_interval": [row["auc"]["all"]["low"], row["auc"]["all"]["high"]],
                    "per_joint_distance": ratio_distance(row["joint_ratios"]) if row.get("joint_ratios") else None,
                    **{k: m.get(k) for k, _ in METRICS}})
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    rows, seen = [], set()
    for folder in a.folders:
        for r in rows_of(Path(folder)):
            if r["motion"].startswith("real") and r["motion"] in seen:
                continue  # the sanity rows depend on the data alone
            seen.add(r["motion"])
            rows.append(r)
    fmt = lambda v, d=3: "–" if v is None else f"{v:.{d}f}"
    head = ["motion", "T", "AUC (95%)", *ASPECTS, "per-joint distance", *(label for _, label in METRICS)]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for r in rows:
        lo, hi = r["auc_interval"]
        lines.append(f"| {r['motion']} | {fmt(r['temperature'], 1)} | {r['auc']['all']:.3f} ({lo:.3f}-{hi:.3f}) | "
                     + " | ".join(f"{r['auc'][k]:.3f}" for k in ASPECTS) + f" | {fmt(r['per_joint_distance'])} | "
                     + " | ".join(fmt(r[k], 1 if k == "jerk_ms3" else 3) for k, _ in METRICS) + " |")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=2))
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
