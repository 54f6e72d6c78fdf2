"""What whole training windows leave out of the training split, and what a clip's ends look like in the features.

    python experiments/locomotion/short_clips.py --window 80 --out experiments/locomotion/results/short_clips_train.json

- Per content (and per style for the runs): the clips, those with at least ``--window`` frames (a whole window:
  ``tau`` + ``window_frames``, 10 + 70 for the presets), the training windows they give, and the median ground
  speed (m/s) of the frames of all clips and of the usable ones.
- Per content, the share of frames away from the clip's ends (``--end-frames``) slower than ``--standing-speed``.
- At a clip's ends: the control's ground speed and the hips' forward offset from the root (metres, + ahead) over
  the first and last ``--end-frames`` frames of every clip, against the clip's middle frame, averaged per content.
  With ``--root-ends truncate`` the root's Gaussian is cut at the clip's ends, so there it lags the body: the
  speed drops and the hips run ahead of the root; ``reflect`` extends the track first
  (``data.features.smooth_track``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.data import features as F


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", default="train")
    ap.add_argument("--data", default=None)
    ap.add_argument("--window", type=int, default=80, help="frames of a whole training window (tau + window_frames)")
    ap.add_argument("--end-frames", type=int, default=12)
    ap.add_argument("--root-ends", default="truncate", choices=F.ROOT_ENDS)
    ap.add_argument("--standing-speed", type=float, default=0.3, help="m/s: slower counts as standing")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    clips = D.load_split(a.split, a.data, F.FeatureSettings(root_ends=a.root_ends))
    out = {"command": " ".join(sys.argv), "split": a.split, "window": a.window, "root_ends": a.root_ends,
           "contents": {}, "run_styles": {}, "ends": {}}
    k = a.end_frames
    for content in D.CONTENTS:
        cs = [c for c in clips if c.content == content]
        if not cs:
            continue
        n = np.array([c.features.num_frames for c in cs])
        speed = [np.hypot(c.features.controls[:, 0], c.features.controls[:, 1]) * c.features.fps for c in cs]
        usable = n >= a.window
        out["contents"][content] = {
            "clips": len(cs), "usable_clips": int(usable.sum()), "frames": int(n.sum()),
            "usable_frames": int(n[usable].sum()), "windows": int(np.maximum(n - a.window + 1, 0).sum()),
            "median_speed_ms": float(np.median(np.concatenate(speed))),
            "median_speed_ms_usable": float(np.median(np.concatenate([s for s, u in zip(speed, usable) if u])))
            if usable.any() else None,
            # Standing: the share of frames more than --end-frames from a clip's ends whose control speed is below
            # --standing-speed (what a stop-and-go path asks for while it stands).
            "standing_share": float(np.mean(np.concatenate([s[k : len(s) - k] < a.standing_speed
                                                            for s in speed])))}
        if content == "run":
            for style in D.STYLES:
                m = n[[c.style == style for c in cs]]
                out["run_styles"][style] = {"clips": len(m), "usable_clips": int((m >= a.window).sum()),
                                            "median_frames": float(np.median(m))}
        long = [(c, s) for c, s in zip(cs, speed) if c.features.num_frames >= 2 * k + 1]
        hips = [c.features.poses[:, c.features.skeleton.pose_joints.index(c.features.skeleton.hips), 2] for c, _ in long]
        mid = [c.features.num_frames // 2 for c, _ in long]
        out["ends"][content] = {
            "speed_ms_first": np.mean([s[:k] for _, s in long], 0).round(3).tolist(),
            "speed_ms_middle": float(np.mean([s[i] for (_, s), i in zip(long, mid)])),
            "speed_ms_last": np.mean([s[-k:] for _, s in long], 0).round(3).tolist(),
            "hips_forward_m_first": np.mean([h[:k] for h in hips], 0).round(4).tolist(),
            "hips_forward_m_middle": float(np.mean([h[i] for h, i in zip(hips, mid)])),
            "hips_forward_m_last": np.mean([h[-k:] for h in hips], 0).round(4).tolist()}
    print(json.dumps({"contents": out["contents"], "run_styles": out["run_styles"]}, indent=1))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
