"""What every benchmark shares: the machine, the commit, alternating-pairs timing and one result schema.

A script in this folder imports it as ``import harness`` (Python puts a script's own folder on the path). Every
result file has the same four parts (:func:`result`):

* ``machine``: :func:`machine` (CPU model, cores, jax and jaxlib versions, backend, devices, Python);
* ``commit``: the checkout's ``HEAD`` (with ``-dirty`` when ``src/`` or ``benchmarks/`` has uncommitted changes);
* ``command``: the command line that wrote it;
* ``figures``: what was measured (settings, times, ratios, differences), as the script lays them out.

On a shared machine whose speed drifts by up to 2x between minutes, two separate runs cannot resolve a 5% change:
:func:`alternating` times two (or more) functions call by call in one process, in ABBA order, so that drift hits
all alike, and :func:`paired_ratio` summarises the per-pair ratios.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def machine() -> dict:
    """The machine a figure was measured on."""
    import jax
    import jaxlib

    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "jax": jax.__version__,
            "jaxlib": jaxlib.__version__, "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "python": platform.python_version()}


def commit() -> str:
    """``HEAD`` of this checkout, ``-dirty`` when the measured code (``src/``, ``benchmarks/``) has changes."""
    git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    head = git("rev-parse", "HEAD") or "unknown"
    return head + ("-dirty" if git("status", "--porcelain", "--", "src", "benchmarks") else "")


def command() -> str:
    return " ".join(["python", *sys.argv])


def result(figures: dict) -> dict:
    """The result schema: ``{"machine", "commit", "command", "date", "figures"}``."""
    return {"machine": machine(), "commit": commit(), "command": command(), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "figures": figures}


def write(path, report: dict, indent: int = 1) -> None:
    """Print ``report`` and, with a ``path``, write it there (atomically: a half-written file never replaces a
    good one)."""
    text = json.dumps(report, indent=indent)
    print(text)
    if path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text + "\n")
        tmp.replace(path)


def timed(fn: Callable, *args, repeats: int) -> list[float]:
    """``repeats`` wall times (s) of ``fn(*args)``, each to ``block_until_ready``."""
    import jax

    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out.append(time.perf_counter() - t)
    return out


def alternating(timers: dict[str, Callable], pairs: int, warmup: int = 0) -> dict[str, list[float]]:
    """Per-call wall times of each ``timers[name]()`` (to ``block_until_ready``), ``pairs`` rounds in ABBA order
    (the order reversed every other round), after ``warmup`` untimed calls of each."""
    import jax

    for fn in timers.values():
        for _ in range(warmup):
            jax.block_until_ready(fn())
    names, times = list(timers), {name: [] for name in timers}
    for i in range(pairs):
        for name in names if i % 2 == 0 else names[::-1]:
            t = time.perf_counter()
            jax.block_until_ready(timers[name]())
            times[name].append(time.perf_counter() - t)
    return times


def paired_ratio(numerator: list[float], denominator: list[float]) -> dict:
    """Median and quartiles of the per-pair ratios ``numerator[i] / denominator[i]``."""
    ratios = [a / b for a, b in zip(numerator, denominator)]
    p25, _, p75 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else (ratios[0],) * 3
    return {"median": statistics.median(ratios), "p25": p25, "p75": p75, "pairs": len(ratios)}


def summary(ts: list[float]) -> dict:
    """Median, quartiles, 99th percentile and minimum of a list of times (s)."""
    ts = sorted(ts)
    q = lambda p: ts[min(len(ts) - 1, int(round(p * (len(ts) - 1))))]
    return {"median_s": statistics.median(ts), "p25_s": q(0.25), "p75_s": q(0.75), "p99_s": q(0.99), "min_s": ts[0],
            "n": len(ts)}
