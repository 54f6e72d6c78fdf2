"""Where a run's samples along the synthetic paths skate, at walking and running speed, from real starts.

    python experiments/locomotion/gait_probe.py --run RUN --paths straight stop-and-go --contents walk run \
        --temperatures 0.2 1.0 --samples 8 --split val --out experiments/locomotion/results/gait_probe_....json
    python experiments/locomotion/gait_probe.py --table results/gait_probe_*.json     # a markdown table

The samples are those of ``evaluate --paths`` (the same starts: real clips of the content spread over the split,
the same path controls and seed). Per run, path, content and temperature, next to the split's real clips of the
content (placed on their own root paths, with their labelled contacts):

- ``skate_sources``: the low toe pairs split by the sampled contact of the two frames, and how often each skates
  (``skate_sources.py``); ``by_root_phase``: the same split by what the path's root does (standing, changing speed,
  steady), with the skating of the toes held in both frames;
- ``toe_height``: the share of frames a toe is low (below the skating metric's contact height), and the toe's
  height quantiles in metres: a toe that lifts too little is low for longer and drags.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data.features import place_poses
from moglow_jax.evaluation import metrics as M
from moglow_jax.evaluation.evaluate import motion_metrics
from moglow_jax.evaluation.paths import CONTENT, SPEEDS, _rollout, _starts
from moglow_jax.runs.run_dir import load_params
from moglow_jax.synthesis import paths as P

sys.path.insert(0, str(Path(__file__).resolve().parent))
from skate_sources import skate_sources, skating_by_phase  # noqa: E402

TOES = ("Toes_L", "Toes_R")


def toe_height(worlds: list[np.ndarray], joints: list[str]) -> dict:
    """Over ``worlds`` ``(F, J, 3)`` each: the share of toe frames below the contact height, and height quantiles."""
    h = np.concatenate([w[:, [joints.index(t) for t in TOES], 1].ravel() for w in worlds])
    return {"low_share": float((h < M.CONTACT_HEIGHT_M).mean()),
            "quantiles_m": dict(zip(("50", "75", "90", "95"), np.quantile(h, [0.5, 0.75, 0.9, 0.95]).round(4).tolist()))}


def real_row(clips, joints, fps) -> dict:
    worlds = [place_poses(c.features.poses, c.features.root) for c in clips]
    row = {"clips": len(clips), **motion_metrics(worlds, fps, [joints.index(n) for n in TOES]),
           "toe_height": toe_height(worlds, joints)}
    # Each clip alone (their lengths differ), pooled by summing the counts.
    parts = [skate_sources(w[None], c.features.contacts[None], joints, fps, skip=0) for w, c in zip(worlds, clips)]
    pairs = {k: sum(p["by_contact_previous_current"][k]["low_pairs"] for p in parts) for k in ("11", "10", "01", "00")}
    skating = {k: sum(p["by_contact_previous_current"][k]["low_pairs"] * p["by_contact_previous_current"][k]["skate_fraction"]
                      for p in parts) for k in pairs}
    total = sum(pairs.values())
    row["skate_sources"] = {"low_pairs": total, "skate_fraction": sum(skating.values()) / max(total, 1),
                            "by_contact_previous_current": {k: {"share_of_low_pairs": pairs[k] / max(total, 1),
                                                                "skate_fraction": skating[k] / max(pairs[k], 1)}
                                                            for k in pairs}}
    return row


def table(files: list[str]) -> str:
    """A markdown table of result files: per run, content, path and temperature, and the real clips' rows."""
    head = ("| run | content | path | T | stance | skating | held toes skating | low toe frames | toe height, 95% (m) |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines, real = [head], {}
    for f in files:
        d = json.loads(Path(f).read_text())
        real.update(d["real"])
        for r in d["rows"]:
            held = r["skate_sources"]["by_contact_previous_current"]["11"]["skate_fraction"]
            lines.append(f"| {Path(d['run']).name} | {r['content']} | {r['path']} | {r['temperature']} | "
                         f"{r['stance_fraction']:.3f} | {r['skate_fraction']:.3f} | {held:.3f} | "
                         f"{r['toe_height']['low_share']:.3f} | {r['toe_height']['quantiles_m']['95']:.3f} |")
    for content, r in real.items():
        lines.append(f"| real clips | {content} | – | – | {r['stance_fraction']:.3f} | {r['skate_fraction']:.3f} | – | "
                     f"{r['toe_height']['low_share']:.3f} | {r['toe_height']['quantiles_m']['95']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--table"]:
        print(table(argv[1:]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="run directory (RUN@STEP: a kept checkpoint)")
    ap.add_argument("--paths", nargs="+", default=list(P.BUILT_IN), choices=list(P.BUILT_IN))
    ap.add_argument("--contents", nargs="+", default=list(SPEEDS), choices=list(SPEEDS))
    ap.add_argument("--temperatures", nargs="+", type=float, default=[0.2])
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split", default="val")
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    cfg, params, normaliser = load_params(a.run)
    m = cfg.model
    clips = D.load_split(a.split, a.data, cfg.features)
    joints = list(clips[0].features.skeleton.pose_joints)
    out = {"command": " ".join(sys.argv), "run": a.run, "split": a.split, "real": {}, "rows": []}
    for content in a.contents:
        out["real"][content] = real_row([c for c in clips if c.content in CONTENT[content]], joints, cfg.fps)
        x0, names = _starts(cfg, normaliser, clips, content, a.samples, "real")
        for route in a.paths:
            root, controls = P.make_path(route, a.frames + m.tau + m.lookahead, cfg.fps, SPEEDS[content], None,
                                         cfg.root_sigma_s, cfg.heading_sigma_s)
            for t in a.temperatures:
                poses, contacts = _rollout(cfg, params, normaliser, np.repeat(controls[None], a.samples, 0), x0, t, a.seed)
                path_root = root[m.tau : m.tau + poses.shape[1]]
                worlds = np.stack([place_poses(p, path_root) for p in poses])
                row = {"path": route, "content": content, "speed_ms": SPEEDS[content], "temperature": t,
                       "samples": a.samples, "start_clips": names,
                       **motion_metrics(list(worlds), cfg.fps, [joints.index(n) for n in TOES]),
                       "toe_height": toe_height(list(worlds), joints),
                       "skate_sources": skate_sources(worlds, contacts, joints, cfg.fps, skip=0),
                       "by_root_phase": skating_by_phase(worlds, contacts, joints, cfg.fps, path_root, skip=0)}
                out["rows"].append(row)
                print(json.dumps({k: row[k] for k in ("path", "content", "temperature", "skate_fraction", "stance_fraction")}
                                 | {"low_share": row["toe_height"]["low_share"],
                                    "held_skate": {p: round(v["held_skate_fraction"], 3)
                                                   for p, v in row["by_root_phase"].items()}}), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
