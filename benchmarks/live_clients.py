"""Frames per second and model step time of the live server against the number of simultaneous viewers.

    python benchmarks/live_clients.py --run pretrained:cpu --clients 1 2 4 8 16 32 --seconds 10 \
        --out benchmarks/results/live_clients_cpu.json

One server (``moglow-jax serve``'s app, on loopback) and, per row, that many WebSocket clients in one child process
(:mod:`moglow_jax.live.load`: each walks, turning every two seconds); over ``--seconds`` after a 2 s warm-up:
each client's frames per second received (the run's rate is the most it can be), the largest gap between two
frames, and the model step's median and 99th percentile as the server timed them. The clients share the machine's
cores with the server, as a person's browser would on one machine.
"""

from __future__ import annotations

import argparse

import harness
import numpy as np

from moglow_jax.live.character import LiveModel
from moglow_jax.live.load import run_clients
from moglow_jax.live.server import BackgroundServer, ServerSettings, create_app


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="pretrained:cpu")
    ap.add_argument("--clients", nargs="+", type=int, default=[1, 2, 4, 8, 16, 32])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    model = LiveModel.load(args.run)
    rows = []
    with BackgroundServer(create_app(model, settings=ServerSettings(max_viewers=max(args.clients)))) as url:
        for n in args.clients:
            r = run_clients(url, n, args.seconds, own_process=True)
            row = {"clients": n, "fps_min": min(r["fps"]), "fps_mean": float(np.mean(r["fps"])),
                   "max_gap_ms": max(r["max_gap_ms"]), "step_ms_median": r["step_ms_median"],
                   "step_ms_p99": r["step_ms_p99"], "errors": len(r["errors"])}
            rows.append(row)
            print(" ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
    report = harness.result({"run": args.run, "fps": model.fps, "seconds": args.seconds, "rows": rows})
    if args.out:
        harness.write(args.out, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
