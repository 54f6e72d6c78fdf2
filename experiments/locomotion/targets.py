"""Count the walking targets a run meets on validation, from `walking_eval.py` and `evaluate --paths` results.

    python experiments/locomotion/targets.py --controls results/walking_curve_val_pad_ends_1500_T03.json \
        --paths results/paths_cpu_pad_ends_1500_val_T03_spread8.json

The targets (raw samples, ratios to the real clips of the same content):
- along the validation controls (`walking_eval.py`'s first row): stance fraction within +-25%, skating at most
  2x, jerk within +-30%;
- along each path and speed (`evaluate --paths`): the same three, foot-locked skating at most 1.2x, and the
  10,000-frame rollout finite with at most 1% of its frames more than 5 cm outside the data's range.
Prints one line per target group and the count met out of the count measurable.
"""

from __future__ import annotations

import argparse
import json
import sys


def _gait(row: dict, real: dict) -> dict[str, bool]:
    return {"stance": abs(row["stance_fraction"] / real["stance_fraction"] - 1) <= 0.25,
            "skating": row["skate_fraction"] <= 2 * real["skate_fraction"],
            "jerk": abs(row["jerk_ms3"] / real["jerk_ms3"] - 1) <= 0.30}


def count(controls: dict, paths: dict) -> list[tuple[str, dict[str, bool]]]:
    """``[(label, {target: met})]``: the validation controls, then every path and speed."""
    groups = [("validation controls", _gait(controls["rows"][0]["controls"], controls["real"]["controls"]))]
    for row in paths["rows"]:
        real = paths["real"][row["content"]]
        met = _gait(row, real)
        met["skating, locked"] = row["skate_fraction_locked"] <= 1.2 * real["skate_fraction"]
        met["rollout"] = (row.get("rollout_nonfinite_frames", 1) == 0
                          and row.get("rollout_fraction_outside_5cm", 1.0) <= 0.01)
        groups.append((f"{row['path']}, {row['speed_ms']} m/s", met))
    return groups


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controls", required=True, help="a walking_eval.py JSON file (its first row is counted)")
    ap.add_argument("--paths", required=True, help="an `evaluate --paths` paths.json")
    a = ap.parse_args(argv)
    with open(a.controls) as f, open(a.paths) as g:
        groups = count(json.load(f), json.load(g))
    for label, met in groups:
        missed = [k for k, v in met.items() if not v]
        print(f"{label}: {sum(met.values())} of {len(met)}" + (f" (missed: {', '.join(missed)})" if missed else ""))
    total = sum(sum(m.values()) for _, m in groups)
    print(f"met {total} of {sum(len(m) for _, m in groups)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
