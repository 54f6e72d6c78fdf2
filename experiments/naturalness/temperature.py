"""Skating, stance, jerk, spread between samples and the naturalness judge's AUC against the sampling temperature.

    python experiments/naturalness/temperature.py --runs ~/runs/cpu ~/runs/demo --temperatures 0.1 0.3 0.5 0.7 1.0 \
        --split val --out experiments/naturalness/results/temperature_val

For each temperature: ``moglow-jax evaluate`` (the split's own controls, 3 samples a clip: skating, stance, jerk,
spread) and the judge (``evaluate --naturalness``: trained on the train split, scored on ``--split``). Writes
``temperature.json`` (one row per run and temperature, the real clips' figures beside) and ``temperature.png``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

from moglow_jax.evaluation.naturalness import ratio_distance

KEYS = ("skate_fraction", "stance_fraction", "jerk_ms3", "diversity_m", "skate_fraction_locked")


def sweep(runs, temperatures, split, out, data=None, max_clips=0, train_clips=0, samples=3) -> dict:
    from moglow_jax.evaluation.evaluate import evaluate_runs
    from moglow_jax.evaluation.naturalness_eval import evaluate_naturalness

    rows, real, sanity = [], None, None
    for i, t in enumerate(temperatures):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # the clips too short to score, named in each report
            table = evaluate_runs(runs, out / f"metrics_T{t:g}", split, data, samples=samples, max_clips=max_clips,
                                  temperature=t)["summary"]["table"]
            judged = evaluate_naturalness(runs, out / f"naturalness_T{t:g}", split, data, temperature=t,
                                          max_clips=max_clips, max_train_clips=train_clips, sanity=i == 0)
        real = {k: table["real data"].get(k) for k in KEYS}
        if i == 0:
            sanity = {k: v["auc"] for k, v in judged["rows"].items() if k.startswith("real")}
        for name, row in table.items():
            if name == "real data":
                continue
            auc = judged["rows"][name]["auc"]
            taken = judged["rows"][name + ", delivered"]["auc"]
            distance = ratio_distance(judged["rows"][name]["joint_ratios"])
            rows.append({"run": name, "temperature": t, **{k: row.get(k) for k in KEYS}, "ratio_distance": distance,
                         "auc": {k: v["auc"] for k, v in auc.items()}, "auc_interval": [auc["all"]["low"], auc["all"]["high"]],
                         "auc_delivered": {k: v["auc"] for k, v in taken.items()}})
            print(json.dumps(rows[-1]), flush=True)
    return {"split": split, "runs": [str(r) for r in runs], "real": real, "sanity": sanity, "rows": rows,
            "chosen": choose(rows)}


def choose(rows: list[dict], tie: float = 0.01) -> dict:
    """Per run, the temperature the judge prefers: the lowest AUC (all aspects); temperatures within ``tie`` of it
    are told apart by the per-joint table's mean |log2(generated / real)| over joints and measures."""
    out = {}
    for name in dict.fromkeys(r["run"] for r in rows):
        mine = [r for r in rows if r["run"] == name]
        best = min(r["auc"]["all"] for r in mine)
        near = [r for r in mine if r["auc"]["all"] <= best + tie]
        out[name] = min(near, key=lambda r: r["ratio_distance"])["temperature"]
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("skate_fraction", "skating fraction"), ("stance_fraction", "stance fraction"), ("jerk_ms3", "jerk (m/s³)"),
              ("diversity_m", "spread between samples (m)"), ("auc", "judge ROC AUC (raw / delivered)"),
              ("ratio_distance", "judge: mean |log2(generated / real)| per joint")]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.6))
    axes = axes.ravel()
    for ax, (key, label) in zip(axes, panels):
        for name in dict.fromkeys(r["run"] for r in result["rows"]):
            rows = sorted((r for r in result["rows"] if r["run"] == name), key=lambda r: r["temperature"])
            ts = [r["temperature"] for r in rows]
            if key == "auc":
                line, = ax.plot(ts, [r["auc"]["all"] for r in rows], "o-", label=name)
                ax.plot(ts, [r["auc_delivered"]["all"] for r in rows], "s--", color=line.get_color())
            else:
                ax.plot(ts, [r[key] for r in rows], "o-", label=name)
        reference = {"auc": 0.5, "ratio_distance": 0.0}.get(key, result["real"].get(key))
        if reference is not None:
            ax.axhline(reference, color="k", ls=":", lw=1, label="real")
        ax.set_xlabel("temperature")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{result['split']} split", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", nargs="+", required=True)
    p.add_argument("--temperatures", nargs="+", type=float, default=[0.1, 0.3, 0.5, 0.7, 1.0])
    p.add_argument("--split", default="val")
    p.add_argument("--data", default=None)
    p.add_argument("--max-clips", type=int, default=0)
    p.add_argument("--train-clips", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--replot", action="store_true", help="redraw temperature.png from OUT/temperature.json")
    a = p.parse_args()
    out = Path(a.out)
    if a.replot:  # the figure (and the choice) again from the saved rows
        result = json.loads((out / "temperature.json").read_text())
        for r in result["rows"]:
            if "ratio_distance" not in r:
                judged = json.loads((out / f"naturalness_T{r['temperature']:g}" / "naturalness.json").read_text())
                r["ratio_distance"] = ratio_distance(judged["rows"][r["run"]]["joint_ratios"])
        result["chosen"] = choose(result["rows"])
        (out / "temperature.json").write_text(json.dumps(result, indent=2))
        plot(result, out / "temperature.png")
        return
    out.mkdir(parents=True, exist_ok=True)
    result = sweep(a.runs, a.temperatures, a.split, out, a.data, a.max_clips, a.train_clips)
    (out / "temperature.json").write_text(json.dumps(result, indent=2))
    plot(result, out / "temperature.png")


if __name__ == "__main__":
    main()
