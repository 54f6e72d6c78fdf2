"""The naturalness judge: can a classifier tell generated motion from motion capture?

The paper asks viewers whether motion looks natural; this module asks a classifier that cannot be tuned to
flatter a model. For each model it is trained to tell the train split's real 2-second windows
(:mod:`.naturalness_features`) from the model's windows generated along the same clips' controls (from each
clip's first ``tau`` real frames, as :func:`.evaluate.generate_along_clips` does), then scores the scored split
(test by default): real windows against windows generated along those clips' controls. The score is the ROC AUC
(0.5: the judge cannot tell them apart; 1.0: every generated window is recognised), with a 95% interval from a
bootstrap that resamples whole clips, overall and per aspect (pose, dynamics, skeleton, feet), and a per-joint
table of generated / real medians (spread, speed, acceleration, jerk).

The classifier is fixed (:class:`JudgeSettings`): scikit-learn's histogram gradient boosting, 200 trees of at most
31 leaves, learning rate 0.1, at least 20 windows a leaf, no early stopping (the two classes hold about as many
windows: the same clips, real and generated), seed 0. The capture's bones are rigid (a BVH file has fixed offsets)
but its joint positions, resampled from 30 to 20 fps, vary their bones' lengths by a millimetre or so: the real
motion the judge reads is put back on each clip's own median bone lengths
(:func:`moglow_jax.data.bones.make_rigid`), so that rigid output is not told apart by that artefact. Sanity rows
show that it is a judge: real against real (one half of each split's clips against the other) near 0.5; real
against the same clips with 1 cm of noise on every joint, or with the arms' swing scaled by 0.8, well above it.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..data import bones
from ..data.features import place_poses
from .naturalness_features import ASPECTS, MEASURES, Windows, joint_ratios, motion_windows

ROWS_ASPECTS = ("all",) + ASPECTS


@dataclass(frozen=True)
class JudgeSettings:
    window_frames: int = 40  # 2 s at 20 fps
    hop_frames: int = 20
    max_iter: int = 200
    learning_rate: float = 0.1
    max_leaf_nodes: int = 31
    min_samples_leaf: int = 20
    bootstrap: int = 1000
    seed: int = 0


DEFAULT_JUDGE = JudgeSettings()


def _design(w: Windows, aspect: str) -> np.ndarray:
    return np.concatenate([w.features[a] for a in ASPECTS], axis=1) if aspect == "all" else w.features[aspect]


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC of ``scores`` for ``labels`` in {0, 1} (the Mann-Whitney statistic, ties counted half)."""
    from scipy.stats import rankdata

    labels = np.asarray(labels, bool)
    n1, n0 = labels.sum(), (~labels).sum()
    if n1 == 0 or n0 == 0:
        return float("nan")
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def bootstrap_interval(scores, labels, groups, n: int, seed: int) -> tuple[float, float]:
    """A 95% percentile interval of the AUC, resampling the clips (``groups``) of each class with replacement."""
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels, bool)
    members = {c: [np.flatnonzero((groups == g) & (labels == c)) for g in np.unique(groups[labels == c])]
               for c in (False, True)}
    values = []
    for _ in range(n):
        idx = np.concatenate([m[i] for c in (False, True) for m in [members[c]]
                              for i in rng.integers(0, len(m), len(m))])
        values.append(auc(scores[idx], labels[idx]))
    return float(np.nanpercentile(values, 2.5)), float(np.nanpercentile(values, 97.5))


def classifier(settings: JudgeSettings):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=settings.max_iter, learning_rate=settings.learning_rate,
                                          max_leaf_nodes=settings.max_leaf_nodes,
                                          min_samples_leaf=settings.min_samples_leaf, early_stopping=False,
                                          random_state=settings.seed)


def judge(train_real: Windows, train_gen: Windows, score_real: Windows, score_gen: Windows,
          settings: JudgeSettings = DEFAULT_JUDGE) -> dict:
    """``{aspect: {"auc", "low", "high"}}`` for ``all`` and each of :data:`ASPECTS`: one classifier per aspect,
    fitted on the train windows (real: 0, generated: 1) and scored on the others."""
    for name, w in (("train real", train_real), ("train generated", train_gen), ("scored real", score_real),
                    ("scored generated", score_gen)):
        if len(w) < 2:
            raise ValueError(f"naturalness: the {name} motion gives {len(w)} windows of {settings.window_frames} frames; "
                             f"the judge needs at least 2 (longer clips, or more of them)")
    from threadpoolctl import threadpool_limits

    labels = np.r_[np.zeros(len(score_real)), np.ones(len(score_gen))]
    groups = np.r_[score_real.group, score_gen.group]
    with threadpool_limits(limits=1, user_api="openmp"):  # one thread: as fast here, and the same on any machine
        return {aspect: _judge_aspect(train_real, train_gen, score_real, score_gen, aspect, labels, groups, settings)
                for aspect in ROWS_ASPECTS}


def _judge_aspect(train_real, train_gen, score_real, score_gen, aspect, labels, groups, settings) -> dict:
    x = np.concatenate([_design(train_real, aspect), _design(train_gen, aspect)])
    y = np.r_[np.zeros(len(train_real)), np.ones(len(train_gen))]
    model = classifier(settings).fit(np.nan_to_num(x, posinf=1e6, neginf=-1e6), y)
    test = np.concatenate([_design(score_real, aspect), _design(score_gen, aspect)])
    scores = model.predict_proba(np.nan_to_num(test, posinf=1e6, neginf=-1e6))[:, 1]
    low, high = bootstrap_interval(scores, labels, groups, settings.bootstrap, settings.seed)
    return {"auc": auc(scores, labels), "low": low, "high": high}


# ------------------------------------------------------------------------------------------ sanity cases


def with_noise(local: np.ndarray, sigma_m: float, seed: int) -> np.ndarray:
    """Local positions with independent Gaussian noise of ``sigma_m`` on every coordinate of every frame."""
    return local + np.random.default_rng(seed).normal(0.0, sigma_m, local.shape)


def with_arm_swing(local: np.ndarray, joints, parents, factor: float) -> np.ndarray:
    """Local positions with the arms' swing scaled by ``factor``: each arm joint's position about the chest moves
    ``factor`` times as far from its mean over the motion; then every bone back at its median length, so that
    only the swing differs."""
    joints = list(joints)
    chest = local[:, joints.index("Chest")]
    out = local.copy()
    for j, name in enumerate(joints):
        if name.startswith(("Shoulder", "UpperArm", "LowerArm", "Hand")):
            rel = local[:, j] - chest
            out[:, j] = chest + rel.mean(0) + factor * (rel - rel.mean(0))
    return bones.make_rigid(out, parents, bones.reference_lengths(local, parents), bones.leg_chains(joints))


# ------------------------------------------------------------------------------------------ report


def ratio_distance(ratios: dict) -> float:
    """How far a per-joint table (:func:`~.naturalness_features.joint_ratios`) is from capture's: the mean of
    ``|log2(generated / real)|`` over joints and measures (0: every median as capture's; 0.26: 20% off on average).
    Graded where the AUC is saturated at 1."""
    return float(np.mean([abs(np.log2(v)) for r in ratios.values() for v in r.values()]))


def format_table(rows: dict) -> list[str]:
    lines = ["| motion | AUC (95% interval) | " + " | ".join(ASPECTS) + " | per-joint distance |",
             "|---" * (len(ASPECTS) + 3) + "|"]
    for name, row in rows.items():
        a = row["auc"]
        distance = f"{ratio_distance(row['joint_ratios']):.3f}" if row.get("joint_ratios") else "–"
        lines.append(f"| {name} | {a['all']['auc']:.3f} ({a['all']['low']:.3f}-{a['all']['high']:.3f}) | "
                     + " | ".join(f"{a[k]['auc']:.3f}" for k in ASPECTS) + f" | {distance} |")
    return lines


def write_report(out_dir: Path, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "naturalness.json").write_text(json.dumps(summary, indent=2))
    s = summary["settings"]
    lines = [f"# Naturalness: real against generated 2 s windows, scored on {summary['scored']}", "",
             f"{summary['train_clips']} training clips, {summary['scored_clips']} scored clips; windows of "
             f"{s['window_frames']} frames every {s['hop_frames']}; temperature {summary['temperature']}. ROC AUC of the "
             "fixed judge (`moglow_jax/evaluation/naturalness.py`): 0.5 cannot tell, 1.0 tells every window. Per-joint "
             "distance: the mean |log2(generated / real)| of the per-joint medians below (0: as capture).", ""]
    lines += format_table(summary["rows"])
    with_ratios = {k: v for k, v in summary["rows"].items() if v.get("joint_ratios")}
    for name, row in with_ratios.items():
        lines += ["", f"## {name}: generated / real medians per joint", "",
                  "| joint | " + " | ".join(MEASURES) + " |", "|---" * (len(MEASURES) + 1) + "|"]
        lines += [f"| {j} | " + " | ".join(f"{r[m]:.2f}" for m in MEASURES) + " |" for j, r in row["joint_ratios"].items()]
    if with_ratios:
        lines += ["", "![joint ratios](joint_ratios.png)"]
        fig, axes = plt.subplots(1, len(with_ratios), figsize=(2.6 * len(with_ratios) + 1, 6), squeeze=False)
        for ax, (name, row) in zip(axes[0], with_ratios.items()):
            joints = list(row["joint_ratios"])
            grid = np.log2([[row["joint_ratios"][j][m] for m in MEASURES] for j in joints])
            im = ax.imshow(grid, cmap="RdBu_r", vmin=-1.5, vmax=1.5, aspect="auto")
            ax.set_xticks(range(len(MEASURES)), MEASURES, rotation=45, ha="right", fontsize=7)
            ax.set_yticks(range(len(joints)), joints, fontsize=6)
            ax.set_title(name, fontsize=7)
            for (i, k), v in np.ndenumerate(grid):
                ax.text(k, i, f"{2**v:.2f}", ha="center", va="center", fontsize=5)
        fig.colorbar(im, ax=axes[0].tolist(), label="log2(generated / real)", shrink=0.6)
        fig.savefig(out_dir / "joint_ratios.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    (out_dir / "naturalness.md").write_text("\n".join(lines) + "\n")


def run_judge(real: tuple[Windows, Windows], generated: tuple[Windows, Windows], joints,
              settings: JudgeSettings, ratios: bool = True) -> dict:
    """One row: the judge's AUCs for ``generated`` (train, scored) against ``real`` (train, scored) windows, and the
    per-joint ratios on the scored windows."""
    row = {"auc": judge(real[0], generated[0], real[1], generated[1], settings),
           "windows": {"train": [len(real[0]), len(generated[0])], "scored": [len(real[1]), len(generated[1])]}}
    if ratios:
        row["joint_ratios"] = joint_ratios(real[1], generated[1], joints)
    return row


def sanity_rows(real_motions: tuple[list, list], roots: tuple[list, list], joints, parents, fps: float,
                settings: JudgeSettings) -> dict:
    """The judge's sanity rows from the real motions (local poses) of the train and scored clips and their roots:
    one half of the clips against the other, and the clips against themselves with noise or less arm swing."""
    cut = lambda motions, rts: motion_windows([(p, place_poses(p, r)) for p, r in zip(motions, rts)], joints, parents,
                                              fps, settings.window_frames, settings.hop_frames)
    real = [cut(m, r) for m, r in zip(real_motions, roots)]
    rows = {}
    def halves(motions, rts):  # a seeded random half of the clips against the rest
        pick = np.random.default_rng(settings.seed).permutation(len(motions)) < len(motions) // 2
        return tuple(cut([x for x, k in zip(motions, pick) if k == side], [x for x, k in zip(rts, pick) if k == side])
                     for side in (True, False))

    halves = [halves(m, r) for m, r in zip(real_motions, roots)]
    rows["real: half of the clips against the other half"] = run_judge(
        (halves[0][0], halves[1][0]), (halves[0][1], halves[1][1]), joints, settings, ratios=False)
    for label, change in (("real + 1 cm noise", lambda p, i: with_noise(p, 0.01, settings.seed + i)),
                          ("real, arm swing 0.8x", lambda p, i: with_arm_swing(p, joints, parents, 0.8))):
        fake = [cut([change(p, i) for i, p in enumerate(m)], r) for m, r in zip(real_motions, roots)]
        rows[label] = run_judge((real[0], real[1]), (fake[0], fake[1]), joints, settings, ratios=False)
    return rows


def delivered(local: np.ndarray, root: np.ndarray, contacts, joints, parents, lengths, fps: float) -> np.ndarray:
    """What a user takes away from a sample: on the bone ``lengths``, then foot-locked (world positions)."""
    from ..synthesis.foot_locking import lock_feet

    world = place_poses(bones.make_rigid(local, parents, lengths, bones.leg_chains(joints)), root)
    return lock_feet(world, joints, fps, contacts)[0]


def summary_header(scored: str, train_clips: int, scored_clips: int, temperature: float,
                   settings: JudgeSettings) -> dict:
    return {"scored": scored, "train_clips": train_clips, "scored_clips": scored_clips,
            "temperature": temperature if math.isfinite(temperature) else None, "settings": asdict(settings)}
