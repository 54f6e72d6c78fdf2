"""``moglow-jax evaluate --naturalness``: the naturalness judge (:mod:`.naturalness`) over runs or a BVH folder.

Rows: the judge's sanity rows (real against real, real with noise, real with less arm swing); each run's raw
samples (the model's own output) and what a user takes away from it (``delivered``: on the rig's bone lengths,
foot-locked); with ``bvh_dir``, the folder's motion (every other file trains the judge, the rest is scored).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ..data import bones
from ..data import dataset as D
from ..data.features import place_poses, rot_y
from ..runs.run_dir import Run, load_params
from ..synthesis.generate import DEFAULT_TEMPERATURE
from .evaluate import check_same_features, generate_along_clips, read_clips
from .naturalness import DEFAULT_JUDGE, JudgeSettings, delivered, run_judge, sanity_rows, summary_header, write_report
from .naturalness_features import motion_windows

#: Clips per sampling batch (clips sorted by length, so each batch pads little).
BATCH_CLIPS = 128


def to_local(world: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Local positions ``(F, J, 3)`` of world positions about a root ``(F, 3)``: the inverse of ``place_poses``."""
    offset = world - np.stack([root[:, 0], np.zeros(len(root)), root[:, 1]], axis=-1)[:, None, :]
    return np.einsum("fba,fjb->fja", rot_y(root[:, 2]), offset)


def sample_clips(cfg, params, normaliser, clips, tau: int, temperature: float, seed: int) -> list[tuple]:
    """Per clip, one sample along its controls from its first ``tau`` real frames: ``(local poses (F - tau, J, 3),
    contacts (F - tau, 4) or None)``, in the clips' order."""
    order = np.argsort([c.features.num_frames for c in clips])
    out = [None] * len(clips)
    for b in range(0, len(order), BATCH_CLIPS):
        chunk = [int(i) for i in order[b : b + BATCH_CLIPS]]
        generated = generate_along_clips(cfg, params, normaliser, [clips[i] for i in chunk], 1, seed + b, tau,
                                         temperature)
        for i, (poses, contacts) in zip(chunk, generated):
            out[i] = (poses[0], None if contacts is None else contacts[0])
    return out


def evaluate_naturalness(runs, out_dir, split: str = "test", data_dir=None, bvh_dir=None,
                         temperature: float = DEFAULT_TEMPERATURE,
                         max_clips: int = 0, max_train_clips: int = 0, seed: int = 0,
                         settings: JudgeSettings = DEFAULT_JUDGE, sanity: bool = True,
                         on_mismatch: str = "stop") -> dict:
    """The judge's table for ``runs`` (or, with ``bvh_dir``, for a folder of BVH files, read with the first run's
    skeleton and features), trained on the train split (``max_train_clips``: a spread subset) and scored on
    ``split`` (``max_clips``: a spread subset). Writes ``naturalness.json``, ``naturalness.md`` and
    ``joint_ratios.png`` into ``out_dir``."""
    if not (math.isfinite(temperature) and temperature >= 0):
        raise ValueError(f"naturalness: temperature must be a finite number >= 0, got {temperature}")
    out_dir = Path(out_dir)
    loaded = [(Path(r), *load_params(r)) for r in runs]
    if not loaded:
        raise ValueError("naturalness: give at least one run (its skeleton and features read the motion)")
    check_same_features(loaded)
    features = loaded[0][1].features
    fps = features.fps
    joints, parents = Run(loaded[0][0]).skeleton()
    tau = max([getattr(c.model, "tau", 0) for _, c, _, _ in loaded] + [0]) or 10
    least = tau + settings.window_frames

    def usable(clips, where):
        kept = [c for c in clips if c.features.num_frames >= least]
        if len(kept) < len(clips):
            warnings.warn(f"naturalness: left out {len(clips) - len(kept)} clips of {where} shorter than {least} frames "
                          f"(tau = {tau} and a {settings.window_frames}-frame window)", stacklevel=3)
        if len(kept) < 4:
            raise ValueError(f"naturalness: {where} has {len(kept)} clips of at least {least} frames; the judge needs 4")
        return kept

    train = usable(D.load_split("train", data_dir, features, max_clips=max_train_clips), "the train split")
    scored_real = usable(D.load_split(split, data_dir, features, max_clips=max_clips), f"the {split} split")
    legs = bones.leg_chains(joints)
    rigid = lambda p: bones.make_rigid(p, parents, bones.reference_lengths(p, parents), legs)  # naturalness.py doc
    motions = lambda clips: ([rigid(c.features.poses[tau:]) for c in clips], [c.features.root[tau:] for c in clips])
    (train_poses, train_roots), (score_poses, score_roots) = motions(train), motions(scored_real)
    cut = lambda pairs: motion_windows(pairs, joints, parents, fps, settings.window_frames, settings.hop_frames)
    real = tuple(cut([(p, place_poses(p, r)) for p, r in zip(ps, rs)])
                 for ps, rs in ((train_poses, train_roots), (score_poses, score_roots)))
    rows = {}
    if sanity:
        rows.update(sanity_rows((train_poses, score_poses), (train_roots, score_roots), joints, parents, fps, settings))
    if bvh_dir:
        theirs = usable(read_clips(None, None, bvh_dir, features, max_clips, (joints, parents), on_mismatch), bvh_dir)
        halves = [theirs[::2], theirs[1::2]]
        gen = tuple(cut([(rigid(c.features.poses[tau:]), place_poses(rigid(c.features.poses[tau:]), c.features.root[tau:]))
                         for c in h])
                    for h in halves)
        rows[str(bvh_dir)] = run_judge(real, gen, joints, settings)
    for run, cfg, params, normaliser in ([] if bvh_dir else loaded):
        name = f"{cfg.model_type} ({run.name})"
        lengths = Run(run).bone_lengths()
        if lengths is None:
            lengths = bones.reference_lengths(train_poses[0], parents)
        raw, taken = [], []
        for clips, roots in ((train, train_roots), (scored_real, score_roots)):
            samples = sample_clips(cfg, params, normaliser, clips, tau, temperature, seed)
            finite = [np.isfinite(p).all() for p, _ in samples]
            if not all(finite):
                warnings.warn(f"naturalness: {name}: {finite.count(False)} non-finite samples left out", stacklevel=2)
            kept = [(s, r) for s, r, ok in zip(samples, roots, finite) if ok]
            raw.append(cut([(p, place_poses(p, r)) for (p, _), r in kept]))
            locked = [(delivered(p, r, c, joints, parents, lengths, fps), r) for (p, c), r in kept]
            taken.append(cut([(to_local(w, r), w) for w, r in locked]))
        rows[name] = run_judge(real, tuple(raw), joints, settings)
        rows[name + ", delivered"] = run_judge(real, tuple(taken), joints, settings)
    summary = summary_header(bvh_dir or split, len(train), len(scored_real), temperature, settings) | {"rows": rows}
    write_report(out_dir, summary)
    return summary
