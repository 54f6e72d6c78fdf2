"""What the naturalness judge reads: fixed summaries of 2-second windows of motion, by aspect.

A motion is its local joint positions ``(F, J, 3)`` (metres, about the root, heading along +Z: the pose features)
and its world positions ``(F, J, 3)`` (for the feet). It is cut into windows of ``window_frames`` frames every
``hop_frames`` frames. Each window becomes one vector per aspect:

* ``pose``: per joint and axis, the local position's mean and standard deviation over the window (``6 J``).
* ``dynamics``: per joint and axis, the mean absolute first, second and third finite differences of the local
  position, as speed (m/s), acceleration (m/s^2) and jerk (m/s^3) (``9 J``).
* ``skeleton``: per bone, the mean and the standard deviation of its length (to the micrometre) over the window
  (``2 (J - 1)``).
* ``feet``: per contact joint (heel and toe of each foot), the share of frames below its contact height, the
  mean horizontal speed in those frames, the share of frames slower than the skating threshold, and its lowest
  and mean height (``20``).

:func:`joint_measures` gives the per-joint quantities the judge's report compares between generated and real
motion: spread (the mean over axes of the standard deviation within a window), speed, acceleration and jerk (mean
magnitudes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.bones import bone_lengths
from ..data.features import CONTACT_HEIGHT_M, CONTACT_JOINTS
from .metrics import SKATE_SPEED_MS

ASPECTS = ("pose", "dynamics", "skeleton", "feet")
MEASURES = ("spread", "speed", "acceleration", "jerk")


@dataclass(frozen=True)
class Windows:
    """Windows of many motions: ``features[aspect]`` ``(N, d)``, ``measures`` ``(N, J, 4)`` (:data:`MEASURES`)
    and ``group`` ``(N,)``, the index of the clip each window came from (windows of one clip are not independent:
    the bootstrap resamples clips)."""

    features: dict
    measures: np.ndarray
    group: np.ndarray

    def __len__(self) -> int:
        return len(self.group)

    def take(self, mask) -> Windows:
        return Windows({k: v[mask] for k, v in self.features.items()}, self.measures[mask], self.group[mask])


def window_starts(frames: int, window: int, hop: int) -> np.ndarray:
    return np.arange(0, frames - window + 1, hop)


def _stack_windows(x: np.ndarray, starts: np.ndarray, window: int) -> np.ndarray:
    return np.stack([x[s : s + window] for s in starts])


def window_features(local: np.ndarray, world: np.ndarray, joints, parents, fps: float, window: int,
                    hop: int) -> tuple[dict, np.ndarray]:
    """One motion's windows: ``({aspect: (n, d)}, measures (n, J, 4))``; ``n`` may be 0 (a motion shorter than a
    window)."""
    local, world = np.asarray(local, np.float64), np.asarray(world, np.float64)
    if local.shape != world.shape or local.ndim != 3 or local.shape[1] != len(joints):
        raise ValueError(f"naturalness: local and world positions must both have shape (frames, {len(joints)}, 3), got "
                         f"{local.shape} and {world.shape}")
    starts = window_starts(len(local), window, hop)
    j = len(joints)
    if not len(starts):
        dims = {"pose": 6 * j, "dynamics": 9 * j, "skeleton": 2 * (j - 1), "feet": 5 * len(CONTACT_JOINTS)}
        return {k: np.zeros((0, d)) for k, d in dims.items()}, np.zeros((0, j, len(MEASURES)))
    w = _stack_windows(local, starts, window)  # (n, T, J, 3)
    diffs = [np.diff(w, n=k, axis=1) * fps**k for k in (1, 2, 3)]
    n = len(starts)
    pose = np.concatenate([w.mean(1).reshape(n, -1), w.std(1).reshape(n, -1)], axis=1)
    dynamics = np.concatenate([np.abs(d).mean(1).reshape(n, -1) for d in diffs], axis=1)
    has_parent = np.asarray(parents) >= 0
    # (n, T, B), to the micrometre: below anything a viewer sees, and float rounding in rigid motion is no tell.
    lengths = np.round(bone_lengths(w, parents)[..., has_parent], 6)
    skeleton = np.concatenate([lengths.mean(1), lengths.std(1)], axis=1)
    ww = _stack_windows(world, starts, window)
    feet = []
    for name in CONTACT_JOINTS:
        p = ww[:, :, joints.index(name)]
        height = p[..., 1]
        speed = np.linalg.norm(np.diff(p[..., [0, 2]], axis=1), axis=-1) * fps  # (n, T - 1)
        low = height[:, 1:] < CONTACT_HEIGHT_M[name.split("_")[0]]
        low_speed = np.where(low, speed, 0.0).sum(1) / np.maximum(low.sum(1), 1)
        feet += [low.mean(1), low_speed, (speed < SKATE_SPEED_MS).mean(1), height.min(1), height.mean(1)]
    feet = np.stack(feet, axis=1)
    measures = np.stack([w.std(1).mean(-1)] + [np.linalg.norm(d, axis=-1).mean(1) for d in diffs], axis=-1)
    return {"pose": pose, "dynamics": dynamics, "skeleton": skeleton, "feet": feet}, measures


def motion_windows(motions, joints, parents, fps: float, window: int, hop: int) -> Windows:
    """:class:`Windows` of motions ``[(local (F, J, 3), world (F, J, 3)), ...]``, each motion its own group."""
    feats, measures, groups = [], [], []
    for i, (local, world) in enumerate(motions):
        f, m = window_features(local, world, list(joints), parents, fps, window, hop)
        feats.append(f)
        measures.append(m)
        groups.append(np.full(len(m), i))
    if not feats:
        raise ValueError("naturalness: no motions to cut into windows")
    out = {k: np.concatenate([f[k] for f in feats]) for k in ASPECTS}
    return Windows(out, np.concatenate(measures), np.concatenate(groups))


def joint_ratios(real: Windows, generated: Windows, joints) -> dict:
    """Per joint and measure, the generated windows' median over the real windows' median: ``{joint: {measure:
    ratio}}``."""
    r, g = np.median(real.measures, axis=0), np.median(generated.measures, axis=0)
    ratio = g / np.maximum(r, 1e-12)
    return {name: {m: float(ratio[j, k]) for k, m in enumerate(MEASURES)} for j, name in enumerate(joints)}
