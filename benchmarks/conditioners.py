"""Training throughput and matrix-product utilisation of every conditioner at the presets' sizes.

    python benchmarks/conditioners.py --out benchmarks/results/train_conditioners.json

Each row is ``run.py``'s training workload in a fresh subprocess (the trainer's compiled step, data parallel as
the trainer runs it, median of ``--repeats`` steps after warm-up): frames/s, the step's matrix-product FLOPs
counted from its jaxpr (``flops.py``, the same count for every conditioner), the GFLOP/s they make, and that over
this machine's float32 matrix-product rate, measured before and after the rows (the mean of the two is used).
"""

from __future__ import annotations

import argparse
import json
import sys

import harness
import run

#: (row name, preset, model settings, batch or None for --batch): the `cpu` preset's conditioner, the others at its
#: K and H, the sizes of the settings study, and `demo`.
ROWS = [
    ("gated TCN, 6 blocks (cpu)", "cpu", [], None),
    ("TCN, 6 blocks", "cpu", ["network=tcn"], None),
    ("LSTM, 2 layers", "cpu", ["network=lstm", "num_layers=2"], None),
    ("GRU, 2 layers", "cpu", ["network=gru", "num_layers=2"], None),
    ("feed-forward", "cpu", ["network=ff"], None),
    ("gated TCN, K 4", "cpu", ["flow_steps=4"], None),
    ("gated TCN, H 64", "cpu", ["hidden=64"], None),
    ("gated TCN, batch 16", "cpu", [], 16),
    ("gated TCN, 61 features", "cpu", ["pose_dim=61"], None),
    ("gated TCN, K 4, H 64 (demo)", "demo", [], None),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--frames", type=int, default=70)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    before = run.run_child("cpu", "matmul", [])["result"]["gflops"]
    rows = []
    for name, preset, sets, batch in ROWS:
        r = run.run_child(preset, "train", sets, batch=batch or args.batch, frames=args.frames, repeats=args.repeats)["result"]
        rows.append({"conditioner": name, "preset": preset, "settings": sets, "batch": batch or args.batch, **{k: r[k] for k in (
            "devices", "median_s", "p25_s", "p75_s", "frames_per_s", "train_flops_per_frame", "achieved_gflops", "compile_s")}})
        print(json.dumps(rows[-1]), file=sys.stderr)
    after = run.run_child("cpu", "matmul", [])["result"]["gflops"]
    peak = (before + after) / 2
    for r in rows:
        r["utilisation_of_matmul_peak"] = r["achieved_gflops"] / peak
    result = harness.result({"batch": args.batch, "frames": args.frames,
                             "matmul_f32_gflops_before_after": [before, after], "rows": rows})
    lines = ["| conditioner | step (s) | frames/s | matmul MFLOP per frame (counted) | GFLOP/s | of matmul peak |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['conditioner']} | {r['median_s']:.3f} | {r['frames_per_s']:,.0f} | {r['train_flops_per_frame'] / 1e6:.2f} | "
              f"{r['achieved_gflops']:.1f} | {100 * r['utilisation_of_matmul_peak']:.0f}% |" for r in rows]
    harness.write(args.out, result, indent=2)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
