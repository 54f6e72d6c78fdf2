"""How a live character's feet do: stance and skating of scripted live sessions, with the online foot locking the
page uses, without it, and with the offline locking ``sample`` applies to a whole clip (the same frames).

    python experiments/live/locking.py --run pretrained:cpu --seeds 0 1 2 3 --out experiments/live/results/locking_cpu.json

A session (60 s at the run's frame rate, temperature 0.3): walk 10 s, walk turning left 6 s, walk 8 s, turning
right 6 s, stop 6 s, run 8 s, walk 16 s; each seed its own character. Skating and stance as ``evaluate`` measures
them (``moglow_jax.evaluation.metrics``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data.features import CONTACT_JOINTS, place_poses
from moglow_jax.evaluation import metrics as M
from moglow_jax.live.character import Character, LiveModel
from moglow_jax.synthesis.foot_locking import lock_feet

SCRIPT = [(10, 1.2, 0.0), (6, 1.2, 0.6), (8, 1.2, 0.0), (6, 1.2, -0.6), (6, 0.0, 0.0), (8, 2.6, 0.0), (16, 1.2, 0.0)]


def session(model, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The locked frames, the same frames before locking, and the sampled contacts."""
    c = Character(model, seed=seed)
    c.start_recording()
    for seconds, speed, turn in SCRIPT:
        c.steering.steer(speed, turn)
        for _ in range(int(seconds * model.fps)):
            c.advance()
    rec = c.stop_recording()
    return rec["world"], place_poses(rec["rigid"], rec["root"]), rec.get("contacts")


def measures(world: np.ndarray, fps: float, toes) -> dict:
    sk = M.foot_skating(world, fps, toes)
    return {"skate_fraction": sk["skate_fraction"], "stance_fraction": M.stance_fraction(world, fps, toes),
            "jerk_ms3": M.jerk(world, fps)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="pretrained:cpu")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    model = LiveModel.load(args.run)
    toes = [model.joints.index(n) for n in CONTACT_JOINTS if n.startswith("Toes")]
    rows = {"online locking (the page)": [], "no locking": [], "offline locking (sample)": []}
    for seed in args.seeds:
        locked, rigid, contacts = session(model, seed)
        rows["online locking (the page)"].append(measures(locked, model.fps, toes))
        rows["no locking"].append(measures(rigid, model.fps, toes))
        rows["offline locking (sample)"].append(measures(lock_feet(rigid, model.joints, model.fps, contacts)[0],
                                                         model.fps, toes))
    table = {name: {k: float(np.mean([r[k] for r in rs])) for k in rs[0]} for name, rs in rows.items()}
    out = {"command": "python " + " ".join(sys.argv), "run": args.run, "seeds": args.seeds, "script": SCRIPT,
           "mean": table, "per_session": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    for name, v in table.items():
        print(f"{name:28s} skating {v['skate_fraction']:.3f}  stance {v['stance_fraction']:.3f}  jerk {v['jerk_ms3']:.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
