"""Paired A/B of the live page's model step: parameters held on the device (as ``LiveModel.load`` keeps them)
against the same parameters as host (numpy) arrays, which the jitted step copies to the device at every call.

    python benchmarks/live_step_ab.py --run pretrained:cpu --pairs 2000 --out benchmarks/results/live_step_ab_cpu.json

One frame's step (batch 1, the streaming :func:`moglow_jax.models.moglow.step`, as ``Character.advance`` calls it),
both versions in one process in ABBA order (:func:`harness.alternating`); the paired ratio device / host is the
figure to quote. Both give the same pose to float rounding (printed).
"""

from __future__ import annotations

import argparse

import harness
import jax
import numpy as np

from moglow_jax.live.character import Character, LiveModel


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="pretrained:cpu")
    ap.add_argument("--pairs", type=int, default=2000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    model = LiveModel.load(args.run)
    character = Character(model)
    for _ in range(20):
        character.advance()
    host = jax.tree_util.tree_map(np.asarray, (model.params, model.plan))
    state, key = character.state, character.key
    control = jax.numpy.zeros((1, model.cfg.model.control_dim), jax.numpy.float32)
    t = character.temperature
    on_device = lambda: model.step(model.params, model.plan, state, control, key, t)[0]
    on_host = lambda: model.step(*host, state, control, key, t)[0]
    difference = float(np.abs(np.asarray(on_device()) - np.asarray(on_host())).max())
    times = harness.alternating({"device": on_device, "host": on_host}, args.pairs, warmup=50)
    figures = {"run": args.run, "device": harness.summary(times["device"]), "host": harness.summary(times["host"]),
               "ratio_device_over_host": harness.paired_ratio(times["device"], times["host"]),
               "max_abs_pose_difference": difference}
    harness.write(args.out, harness.result(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
