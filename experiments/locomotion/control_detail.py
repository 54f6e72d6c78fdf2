"""Does the model step because of the controls' fine detail? Skating and stance along real clips' own controls, along
the same root smoothed, and along the clips' mean control (a smooth path at the clip's own speed and curvature),
next to the captured motion's.

    python experiments/locomotion/control_detail.py --run outputs/locomotion-cpu/moglow --clips 4 --out detail.json

Every variant starts from the clip's first ``tau`` real poses and rolls out 3 samples at temperature 1.0 (one key);
metrics as in ``moglow_jax.evaluation.metrics``, on the validation split's forward walks.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np
from report import report

from moglow_jax.data import dataset as D
from moglow_jax.data.features import controls_from_root, gaussian_smooth, integrate_controls, place_poses
from moglow_jax.evaluation import metrics as M
from moglow_jax.models import registry
from moglow_jax.runs import Run, load_params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--clips", type=int, default=4)
    ap.add_argument("--smooth-s", type=float, default=0.5)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg, params, norm = load_params(args.run)
    m, spec = cfg.model, registry.spec(cfg.model_type)
    joints, _ = Run(args.run).skeleton()
    toes = [joints.index("Toes_L"), joints.index("Toes_R")]
    settings = cfg.features
    walks = [c for c in D.load_split("val", args.data, settings) if c.content == "walk" and c.features.num_frames > 100]
    rows = []
    for clip in walks[: args.clips]:
        ctrl, root = clip.features.controls, clip.features.root
        smooth = gaussian_smooth(root, args.smooth_s * cfg.fps)
        steady = integrate_controls(np.broadcast_to(ctrl.mean(0), ctrl.shape), root[0])
        x0 = np.broadcast_to(norm.poses(clip.features.pose_vectors()[: m.tau]).astype(np.float32), (3, m.tau, m.pose_dim))
        n = len(ctrl) - m.tau
        captured = place_poses(clip.features.poses[m.tau :], root[m.tau :])
        rows.append({"clip": clip.name, "style": clip.style, "controls": "captured motion",
                     "skate_fraction": M.foot_skating(captured, cfg.fps, toes)["skate_fraction"],
                     "stance_fraction": M.stance_fraction(captured, cfg.fps, toes)})
        for name, r in (("real", root), (f"root smoothed {args.smooth_s} s", smooth), ("mean control", steady)):
            u = np.broadcast_to(norm.controls(controls_from_root(r)).astype(np.float32), (3,) + ctrl.shape)
            z = jax.jit(lambda p, k, u, x0: spec.rollout(m, p, k, u, x0, 1.0, n))(params, jax.random.PRNGKey(0),
                                                                                   jnp.asarray(u), jnp.asarray(x0))
            sk = []
            for sample in np.asarray(z, np.float64):
                poses, _ = norm.joints_and_contacts(sample)
                world = place_poses(poses, r[m.tau :])
                sk.append({**M.foot_skating(world, cfg.fps, toes), "stance_fraction": M.stance_fraction(world, cfg.fps, toes)})
            rows.append({"clip": clip.name, "style": clip.style, "controls": name,
                         "speed_ms": float(np.hypot(ctrl[:, 0], ctrl[:, 1]).mean() * cfg.fps),
                         **{k: float(np.mean([one[k] for one in sk]))
                            for k in ("skate_fraction", "contact_speed_ms", "stance_fraction")}})
            print(json.dumps(rows[-1]))
    kinds = dict.fromkeys(r["controls"] for r in rows)
    mean = {key: {v: float(np.mean([r[key] for r in rows if r["controls"] == v])) for v in kinds}
            for key in ("skate_fraction", "stance_fraction")}
    report({"run": args.run, "rows": rows, "mean": mean}, args.out, shown=mean)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
