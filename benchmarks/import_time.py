"""Import time: ``import jax`` alone against ``import jax`` plus a moglow-jax module, in fresh interpreters.

    python benchmarks/import_time.py --repeats 15 --out benchmarks/results/import_time.json

Each repeat starts one interpreter per target, alternating, and times the import inside it
(``time.perf_counter`` around the import statement); the report gives the median of each and of the per-pair
differences (the module's cost beyond jax's own import).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys

import harness

ROOT = harness.ROOT
TARGETS = {
    "jax": "import jax",
    "moglow_jax.models.moglow": "import jax; import moglow_jax.models.moglow",
    "moglow_jax.flows": "import jax; import moglow_jax.flows",
    "moglow_jax.cli (--help path)": "import jax; import moglow_jax.cli",
    "moglow_jax.training.trainer": "import jax; import moglow_jax.training.trainer",
}


def time_import(statement: str) -> float:
    code = f"import time; t = time.perf_counter(); {statement}; print(time.perf_counter() - t)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    times = {name: [] for name in TARGETS}
    for _ in range(args.repeats):
        for name, statement in TARGETS.items():
            times[name].append(time_import(statement))
    base = times["jax"]
    report = {
        "repeats": args.repeats,
        "median_s": {name: statistics.median(t) for name, t in times.items()},
        "median_beyond_jax_s": {name: statistics.median([a - b for a, b in zip(t, base)])
                                for name, t in times.items() if name != "jax"},
        "times_s": times,
    }
    harness.write(args.out, harness.result(report), indent=2)


if __name__ == "__main__":
    main()
