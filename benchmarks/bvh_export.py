"""Time BVH export (inverse kinematics) of a long sample, and report its accuracy.

    python benchmarks/bvh_export.py --frames 10000 --out benchmarks/results/bvh_export.json

The positions are a real test clip's capture (30 fps) repeated to ``--frames`` frames, with independent
Gaussian noise of ``--noise-m`` metres on every joint (so that, as in generated motion, bone lengths do not
quite match the rig). Reported: the closed-form stage alone, the whole fit's first call (compilation
included) and a second call of the same length, the file write and read back, and the position error.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import harness
import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data.bvh import read_bvh, write_bvh
from moglow_jax.data.features import Skeleton, world_positions
from moglow_jax.data.rig import capture_rig
from moglow_jax.synthesis import inverse_kinematics as ik


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--noise-m", type=float, default=0.005)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    path = D.split_files(args.data, "test")[0]
    rig = capture_rig(path)
    bvh = read_bvh(path)
    clip = world_positions(bvh, Skeleton.from_bvh(bvh))
    world = np.concatenate([clip] * (args.frames // len(clip) + 1))[: args.frames]
    world = world + np.random.default_rng(0).normal(scale=args.noise_m, size=world.shape)
    t0 = time.perf_counter()
    ik.closed_form(rig, world)
    closed_s = time.perf_counter() - t0
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        fitted = ik.fit(rig, world)
        times.append(time.perf_counter() - t0)
    tmp = Path("/tmp/moglow_bvh_export_benchmark.bvh")
    t0 = time.perf_counter()
    write_bvh(fitted, tmp, precision=9)
    back = read_bvh(tmp)
    io_s = time.perf_counter() - t0
    err = np.linalg.norm(ik.pose_positions(rig, back) - world, axis=-1)
    result = {
        "frames": args.frames, "noise_m": args.noise_m, "closed_form_s": round(closed_s, 3),
        "fit_first_call_s": round(times[0], 3), "fit_second_call_s": round(times[1], 3), "write_and_read_s": round(io_s, 3),
        "mean_error_m": float(err.mean()), "max_error_m": float(err.max()),
    }
    harness.write(args.out, harness.result(result), indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
