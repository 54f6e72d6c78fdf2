"""The naturalness study's rows: each run's judge and motion figures from `temperature.py` outputs, one table.

    python experiments/naturalness/study_table.py ~/runs/nat/temperature_val ~/runs/nat/study_val \
        --temperature 0.3 --out experiments/naturalness/results/study_val

Each argument is a `temperature.py --out` folder (``temperature.json``, ``metrics_T*/metrics.json``). Writes
``OUT.json`` and ``OUT.md``: per run at ``--temperature``, the judge's AUCs and per-joint distance, stance, skating,
jerk, spread between samples, the raw samples' bone-length deviation and the NLL. ``--keep OUT.json`` starts from
the rows of an earlier table (runs whose folders are gone), a run measured again replacing its row:

    python experiments/naturalness/study_table.py ~/runs/nat/study_cpu_bone_4500_seed0_val \
        --keep experiments/naturalness/results/study_val.json --out experiments/naturalness/results/study_val
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from moglow_jax.evaluation.naturalness import ASPECTS

COLUMNS = (("nll_nats_per_dim", "NLL", 3), ("stance_fraction", "stance", 3), ("skate_fraction", "skating", 3),
           ("jerk_ms3", "jerk", 0), ("diversity_m", "spread (m)", 3), ("bone_dev_p99_m", "bone p99 (m)", 3),
           ("bone_dev_max_m", "bone max (m)", 3))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+")
    p.add_argument("--temperature", type=float, default=0.3)
    p.add_argument("--out", required=True)
    p.add_argument("--keep", default=None, help="an earlier table's JSON whose rows are kept")
    a = p.parse_args()
    rows, real = [], None
    if a.keep:
        kept = json.loads(Path(a.keep).read_text())
        if kept["temperature"] != a.temperature:
            raise SystemExit(f"--keep {a.keep}: its rows are at temperature {kept['temperature']}, not {a.temperature}")
        rows, real = kept["rows"], kept["real"]
    for folder in map(Path, a.folders):
        result = json.loads((folder / "temperature.json").read_text())
        metrics = json.loads((folder / f"metrics_T{a.temperature:g}" / "metrics.json").read_text())["table"]
        real = real or metrics["real data"]
        for r in result["rows"]:
            if r["temperature"] != a.temperature:
                continue
            m = metrics[r["run"]]
            rows = [k for k in rows if k["run"] != r["run"]]
            rows.append({"run": r["run"], "temperature": a.temperature, "auc": r["auc"],
                         "per_joint_distance": r["ratio_distance"], **{k: m.get(k) for k, _, _ in COLUMNS}})
    fmt = lambda v, d: "–" if v is None else f"{v:.{d}f}"
    head = ["run", "AUC", *ASPECTS, "per-joint distance", *(label for _, label, _ in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|",
             "| real clips | – | – | – | – | – | – | " + " | ".join(fmt(real.get(k), d) for k, _, d in COLUMNS) + " |"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['auc']['all']:.3f} | " + " | ".join(f"{r['auc'][k]:.3f}" for k in ASPECTS)
                     + f" | {r['per_joint_distance']:.3f} | " + " | ".join(fmt(r[k], d) for k, _, d in COLUMNS) + " |")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"temperature": a.temperature, "real": real, "rows": rows}, indent=2))
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
