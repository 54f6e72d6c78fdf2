"""What the judge reads a style from, and whether a style-conditioned model's samples carry it.

    python experiments/style/style_cues.py --run ~/runs/style/cpu-style-level --judge ~/runs/style/judge-poses \
        --split val --temperature 1.0 --style-strength 3 --out experiments/style/results/style_cues_val_cpu_level.json

The judge sees each 2 s window's joint positions about their mean over the window (``style_judge.centred``), so a
style can only be read from how the joints move, not from a posture. Three measurements, per style, on the split's
real clips and on the run's samples along the same clips' controls (each asked for its clip's style):

- **Where the judge looks**: the share of the judge's input-times-gradient attribution (``|x * d log p(style) / dx|``,
  summed over the window's frames and the three axes) that falls on each joint group, on real windows of the style.
- **How much each group moves**: the root-mean-square of its joints' positions about their window mean (metres),
  real and sampled, and the sampled over real ratio.
- **Does it decide the reading**: the judge's accuracy on the sampled windows as they are, then with one group's
  motion rescaled, per joint and axis, to the real clips' amplitude of that style (``rescaled``); a group whose
  rescaling raises the accuracy carries a cue the samples miss; with every joint rescaled
  (``judge_samples_all_rescaled``), what is still missed is in the timing and shape of the motion, not its size.
  Per joint, the amplitudes along the root's axes (``joints_rms_m``: X left, Y up, Z forward).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from moglow_jax.data import dataset as D
from moglow_jax.evaluation import metrics as M
from moglow_jax.evaluation.evaluate import _generate
from moglow_jax.evaluation.style_judge import JudgeNet, StyleJudge
from moglow_jax.runs.run_dir import load_params
from moglow_jax.synthesis.styles import style_strengths


def group_columns(joints: list[str]) -> dict[str, np.ndarray]:
    """Each joint group's feature columns (3 per joint, in the judge's ``(F, 3J)`` layout)."""
    return {name: np.array([3 * j + a for j in idx for a in range(3)])
            for name, idx in M.joint_group_indices(joints).items()}


def clip_windows(judge: StyleJudge, poses: np.ndarray) -> np.ndarray:
    """A clip's judge windows ``(N, window, 3J)`` (a judge of the poses alone reads no control)."""
    return judge.windows(poses, np.zeros((len(poses), 3)))


def attribution(judge: StyleJudge, windows: np.ndarray, style: int) -> np.ndarray:
    """Per feature column, the mean over windows of ``|x * d log p(style) / dx|`` summed over frames."""
    net = JudgeNet(judge.cfg.hidden)

    def log_p(x):
        logits, _ = net.apply(judge.params, x[None])
        return jax.nn.log_softmax(logits[0])[style]

    grads = jax.vmap(jax.grad(log_p))(jnp.asarray(windows))
    return np.abs(np.asarray(grads) * windows).sum(axis=1).mean(axis=0)


def accuracy(judge: StyleJudge, windows: np.ndarray, style: int) -> float:
    logits, _ = judge.window_logits(windows)
    return float(np.mean(np.argmax(logits, axis=-1) == style))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a style-conditioned run (RUN@STEP allowed)")
    ap.add_argument("--judge", required=True, help="a judge of the poses alone (`moglow-jax judge --poses-only`)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--style-strength", default="1", help="one number, or STYLE=K,... per style")
    ap.add_argument("--samples", type=int, default=2, help="samples per clip's controls")
    ap.add_argument("--data", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    strength = style_strengths(a.style_strength)
    judge = StyleJudge.load(a.judge)
    if judge.cfg.controls:
        sys.exit(f"style_cues: {a.judge} reads the controls too; give a judge of the poses alone (--poses-only)")
    cfg, params, normaliser = load_params(a.run)
    tau = cfg.model.tau
    clips = [c for c in D.load_split(a.split, a.data, cfg.features)
             if c.style in D.STYLES and c.features.num_frames > tau + judge.cfg.window]
    generated = _generate(cfg, params, normaliser, clips, a.samples, a.seed, tau, a.temperature, strength)
    columns = group_columns(judge.joints)
    scale = judge.std[: 3 * len(judge.joints)]  # normalised units back to metres
    per_style = {}
    for si, style in enumerate(D.STYLES):
        mine = [i for i, c in enumerate(clips) if c.style == style]
        real = np.concatenate([clip_windows(judge, clips[i].features.poses[tau:]) for i in mine])
        fake = np.concatenate([clip_windows(judge, p) for i in mine for p in generated[i][0]])
        attr = attribution(judge, real, si)
        real_rms = np.sqrt((real**2).mean(axis=(0, 1)))  # per column, normalised units
        fake_rms = np.sqrt((fake**2).mean(axis=(0, 1)))
        row = {"clips": len(mine), "real_windows": len(real), "sampled_windows": len(fake),
               "judge_real": accuracy(judge, real, si), "judge_samples": accuracy(judge, fake, si), "groups": {}}
        for group, cols in columns.items():
            rescaled = fake.copy()
            rescaled[..., cols] *= real_rms[cols] / np.maximum(fake_rms[cols], 1e-9)
            metres = lambda rms: float(np.sqrt(np.mean((rms[cols] * scale[cols]) ** 2)))
            row["groups"][group] = {
                "attribution_share": float(attr[cols].sum() / attr.sum()),
                "rms_real_m": metres(real_rms), "rms_samples_m": metres(fake_rms),
                "rms_ratio": metres(fake_rms) / metres(real_rms),
                "judge_samples_rescaled": accuracy(judge, rescaled, si),
            }
        rescaled = fake * real_rms / np.maximum(fake_rms, 1e-9)
        row["judge_samples_all_rescaled"] = accuracy(judge, rescaled, si)
        row["joints_rms_m"] = {name: {"real": (real_rms * scale)[3 * j : 3 * j + 3].tolist(),
                                      "samples": (fake_rms * scale)[3 * j : 3 * j + 3].tolist()}
                               for j, name in enumerate(judge.joints)}
        per_style[style] = row
        print(json.dumps({style: {"real": row["judge_real"], "samples": row["judge_samples"],
                                  **{g: [round(v["attribution_share"], 2), round(v["rms_ratio"], 2),
                                         round(v["judge_samples_rescaled"], 2)] for g, v in row["groups"].items()}}}),
              flush=True)
    normal = per_style["normal"]["groups"]
    for row in per_style.values():  # each style's motion against normal's, real and sampled
        for group, g in row["groups"].items():
            g["real_over_normal"] = g["rms_real_m"] / normal[group]["rms_real_m"]
            g["samples_over_normal"] = g["rms_samples_m"] / normal[group]["rms_samples_m"]
    out = {"command": " ".join(sys.argv), "run": a.run, "judge": a.judge, "split": a.split,
           "temperature": a.temperature, "style_strength": strength, "samples": a.samples, "groups": list(M.JOINT_GROUPS),
           "per_style": per_style}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
