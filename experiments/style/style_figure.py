"""The seven styles walking the same path side by side, and the judge's probabilities along a blend of two styles.

    python experiments/style/style_figure.py --run ~/runs/style/demo-style --judge ~/runs/style/judge \
        --out experiments/style/results

Writes ``styles_side_by_side.png`` (one panel per requested style: the skeleton every 0.5 s of a straight walk,
seen from the side, the walk's direction to the right), ``style_blend.png`` (the judge's probability of each style
for samples asked for ``(1 - t) * a + t * b``, ``t`` from 0 to 1) and ``style_figure.json`` (every probability,
with the command and the commit).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data.dataset import STYLES
from moglow_jax.data.features import place_poses
from moglow_jax.evaluation.paths import SPEEDS
from moglow_jax.evaluation.style_eval import path_start_poses
from moglow_jax.evaluation.style_judge import StyleJudge
from moglow_jax.runs import Run, load_params
from moglow_jax.synthesis import paths as P
from moglow_jax.synthesis.generate import generate_poses
from moglow_jax.synthesis.styles import blend, style_strengths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--judge", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=160)
    ap.add_argument("--samples", type=int, default=4, help="samples per request for the judge's probabilities")
    ap.add_argument("--blend", nargs=2, default=["elderly", "youthful"], metavar=("A", "B"))
    ap.add_argument("--blend-steps", type=int, default=6)
    ap.add_argument("--data", default=None, help="dataset folder (per-style starts of a run saved without them)")
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--start", choices=("style", "walk", "mean"), default="style",
                    help="side by side, each style from a training walk of its own (as `moglow-jax sample --style`), "
                         "every style from the run's one walk, or from the mean pose; the blend starts from the run's "
                         "one walk (or the mean pose with mean)")
    ap.add_argument("--style-strength", default="1",
                    help="side by side: each request's strength, one number or one per style (elderly=6,active=1)")
    ap.add_argument("--blend-strength", type=float, default=1.0,
                    help="the strength of every request along the blend (synthesis/styles.strengthen; 1: plainly)")
    args = ap.parse_args(argv)
    strength = style_strengths(args.style_strength)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg, params, normaliser = load_params(args.run)
    judge = StyleJudge.load(args.judge)
    m = cfg.model
    run = Run(args.run)
    _, parents = run.skeleton()
    side_start, side_poses = path_start_poses(run, cfg, args.start, args.data)
    blend_start, blend_poses = path_start_poses(run, cfg, "mean" if args.start == "mean" else "walk", args.data)
    root, controls = P.make_path("straight", args.frames + m.tau, cfg.fps, SPEEDS["walk"], None, cfg.root_sigma_s,
                                 cfg.heading_sigma_s)

    def judged(request, start_poses, style_strength=1.0):
        poses, _ = generate_poses(cfg, params, normaliser, controls, args.samples, args.temperature, 0, request,
                                  start_poses, style_strength)
        probs = [judge.probabilities(p[m.tau :], controls[m.tau : len(p)])[0] for p in poses]
        return poses, np.mean(probs, axis=0)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(STYLES), 1, figsize=(11, 1.45 * len(STYLES)), sharex=True)
    side = {}
    for ax, style in zip(axes, STYLES):
        poses, probs = judged(style, side_poses if side_poses is None or side_poses.ndim == 2
                              else side_poses[STYLES.index(style)], strength[style])
        side[style] = probs.tolist()
        world = place_poses(poses[0], root[: len(poses[0])])
        times = list(range(m.tau + 10, len(world), int(cfg.fps) // 2))
        for k, t in enumerate(times):
            w = world[t] - world[m.tau + 10, 0] * np.array([1, 0, 1])  # the walk starts at the panel's left
            for j, p in enumerate(parents):
                if p >= 0:
                    ax.plot([w[j, 2], w[p, 2]], [w[j, 1], w[p, 1]], color=plt.cm.viridis(k / len(times)), lw=1.2)
        ax.set_ylabel(style if strength[style] == 1 else f"{style}\n(x{strength[style]:g})", fontsize=9)
        ax.text(1.0, 0.5, f" judged {STYLES[int(np.argmax(probs))]}\n ({probs.max():.2f})", transform=ax.transAxes,
                fontsize=8, va="center")
        ax.set_aspect("equal")
        ax.set_yticks([])
    axes[-1].set_xlabel("forward (m); the skeleton every 0.5 s, seen from the side")
    fig.tight_layout()
    fig.savefig(out / "styles_side_by_side.png", dpi=90)
    plt.close(fig)

    a, b = args.blend
    rows = [(t, judged(vector, blend_poses, args.blend_strength)[1]) for t, vector in blend(a, b, args.blend_steps)]
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for i, style in enumerate(STYLES):
        ax.plot([t for t, _ in rows], [p[i] for _, p in rows], "o-" if style in (a, b) else "-", label=style,
                lw=2 if style in (a, b) else 1)
    strength_note = f", strength {args.blend_strength:g}" if args.blend_strength != 1 else ""
    ax.set_xlabel(f"share of {b} in the request (the rest {a}){strength_note}")
    ax.set_ylabel("judge's probability")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "style_blend.png", dpi=90)
    plt.close(fig)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    result = {"command": " ".join(["python", *sys.argv]), "commit": commit, "run": args.run, "judge": args.judge,
              "samples": args.samples, "temperature": args.temperature, "style_strength": strength,
              "blend_strength": args.blend_strength,
              "start_side_by_side": side_start, "start_blend": blend_start, "side_by_side_probabilities": side,
              "blend": {"from": a, "to": b, "rows": [{"share_of_b": t, "probabilities": p.tolist()} for t, p in rows]},
              "styles": list(STYLES)}
    (out / "style_figure.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({"side_by_side": {s: STYLES[int(np.argmax(p))] for s, p in side.items()},
                      "blend": [[round(t, 2), STYLES[int(np.argmax(p))]] for t, p in rows]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
