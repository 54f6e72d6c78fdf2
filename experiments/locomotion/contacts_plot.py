"""Foot contacts over time, real against sampled: a picture of whether a model steps.

    python experiments/locomotion/contacts_plot.py --run ~/runs/walking/main --out experiments/locomotion/contacts.png

For one validation walk (the longest, or ``--clip``), four rows per panel (heel and toe of each foot; dark: in
contact): the capture's contacts, a sample along the walk's own controls (from its first real poses), and a
sample along a straight path at the walk's mean speed (from the mean pose). Below each, the toes' horizontal
speed, with the 0.25 m/s stance threshold.
"""

from __future__ import annotations

import argparse

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data.features import CONTACT_JOINTS, place_poses
from moglow_jax.runs import load_params
from moglow_jax.synthesis import paths
from moglow_jax.synthesis.generate import generate_poses


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--clip", default=None)
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--data", default=None)
    args = ap.parse_args(argv)
    cfg, params, normaliser = load_params(args.run)
    m = cfg.model
    walks = [c for c in D.load_split("val", args.data, cfg.features) if c.content == "walk"]
    clip = next(c for c in walks if c.name == args.clip) if args.clip else max(walks, key=lambda c: c.features.num_frames)
    f = clip.features
    joints = list(f.skeleton.pose_joints)
    toes = [joints.index("Toes_L"), joints.index("Toes_R")]
    import jax
    import jax.numpy as jnp

    from moglow_jax.models import registry

    x0 = normaliser.poses(f.pose_vectors()[None, : m.tau]).astype(np.float32)
    c = normaliser.controls(f.controls[None]).astype(np.float32)
    z = registry.spec(cfg.model_type).rollout(m, params, jax.random.PRNGKey(0), jnp.asarray(c), jnp.asarray(x0),
                                              args.temperature, f.num_frames - m.tau)
    along, along_contacts = normaliser.joints_and_contacts(np.asarray(z, np.float64))
    speed = np.hypot(*f.controls[:, :2].T).mean() * cfg.fps
    root, controls = paths.make_path("straight", f.num_frames, cfg.fps, speed, None, cfg.root_sigma_s, cfg.heading_sigma_s)
    lines, line_contacts = generate_poses(cfg, params, normaliser, controls, 1, args.temperature, 0)
    line, line_contacts = lines[0], None if line_contacts is None else line_contacts[0]
    sampled_contacts = None if along_contacts is None else along_contacts[0]
    panels = [("capture", place_poses(f.poses, f.root), f.contacts),
              ("sampled along its controls", place_poses(along[0], f.root[m.tau :]), sampled_contacts),
              (f"sampled along a straight line at {speed:.2f} m/s", place_poses(line, root), line_contacts)]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2 * len(panels), 1, figsize=(9, 1.6 * 2 * len(panels)), sharex=True,
                             gridspec_kw={"height_ratios": [1, 1] * len(panels)})
    for k, (title, world, contacts) in enumerate(panels):
        ax, sp = axes[2 * k], axes[2 * k + 1]
        t0 = 0 if k == 0 else m.tau
        t = (t0 + np.arange(len(world))) / cfg.fps
        if contacts is not None:
            ax.imshow(contacts.T, aspect="auto", cmap="Greys", vmin=0, vmax=1, interpolation="nearest",
                      extent=(t[0], t[-1], len(CONTACT_JOINTS) - 0.5, -0.5))
        ax.set_yticks(range(len(CONTACT_JOINTS)), CONTACT_JOINTS, fontsize=7)
        ax.set_title(f"{title}: contacts" + ("" if contacts is not None else " (not modelled)"), fontsize=9)
        v = np.hypot(*np.diff(world[:, toes][..., [0, 2]], axis=0).transpose(2, 0, 1)) * cfg.fps
        sp.plot(t[1:], v[:, 0], lw=0.8, label="Toes_L")
        sp.plot(t[1:], v[:, 1], lw=0.8, label="Toes_R")
        sp.axhline(0.25, color="k", lw=0.5, ls="--")
        sp.set_ylim(0, 3)
        sp.set_ylabel("toe m/s", fontsize=7)
        stance = float((v < 0.25).mean())
        sp.text(0.99, 0.8, f"stance fraction {stance:.2f}", transform=sp.transAxes, ha="right", fontsize=8)
    axes[1].legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{clip.name}, {args.run.rstrip('/').split('/')[-1]}, temperature {args.temperature}", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
