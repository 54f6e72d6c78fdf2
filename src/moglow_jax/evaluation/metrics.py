"""Motion metrics on world joint positions ``(F, J, 3)`` in metres, Y up, at ``fps`` frames per second.

* Foot skating: a toe joint (``Toes_L``/``Toes_R``) is in contact in a pair of consecutive frames when
  its height is below :data:`CONTACT_HEIGHT_M` (6 cm; the toe joint sits about 4.3 cm above the floor when
  planted in this data) in both; the pair skates when the toe's horizontal speed exceeds
  :data:`SKATE_SPEED_MS` (0.25 m/s; 95% of real contact pairs are slower). Reported: the fraction of contact
  pairs that skate, and the mean horizontal speed over contact pairs (m/s).
* Stance fraction: the share of frames (over both toes) in which a toe's horizontal speed is below
  :data:`SKATE_SPEED_MS`: about half of a real walk's frames; a gliding character has almost none.
* Jerk: mean magnitude of the third time-derivative of joint positions (m/s^3), finite differences.
* Diversity: mean over frames and joints of the standard deviation across samples drawn for the same
  controls (m); 0 for a deterministic model.
* Fréchet kinetic distance: per clip, per-joint mean kinetic energy (``0.5 |v|^2``, unit mass, m^2/s^2)
  and mean acceleration magnitude (m/s^2) form a 2J-vector; the Fréchet distance between Gaussians
  fitted to the real and generated sets of vectors.
"""

from __future__ import annotations

import numpy as np

CONTACT_HEIGHT_M = 0.06
SKATE_SPEED_MS = 0.25


def foot_skating(world: np.ndarray, fps: float, toe_indices) -> dict:
    speeds, skating = [], []
    for j in toe_indices:
        y = world[:, j, 1]
        v = np.linalg.norm(np.diff(world[:, j][:, [0, 2]], axis=0), axis=1) * fps
        contact = (y[1:] < CONTACT_HEIGHT_M) & (y[:-1] < CONTACT_HEIGHT_M)
        speeds.append(v[contact])
        skating.append(v[contact] > SKATE_SPEED_MS)
    speeds, skating = np.concatenate(speeds), np.concatenate(skating)
    return {"contact_pairs": int(len(speeds)), "skate_fraction": float(skating.mean()) if len(speeds) else float("nan"),
            "contact_speed_ms": float(speeds.mean()) if len(speeds) else float("nan")}


def stance_fraction(world: np.ndarray, fps: float, toe_indices) -> float:
    if len(world) < 2:
        return float("nan")
    v = np.linalg.norm(np.diff(world[:, list(toe_indices)][..., [0, 2]], axis=0), axis=-1) * fps
    return float((v < SKATE_SPEED_MS).mean())


def jerk_magnitudes(world: np.ndarray, fps: float) -> np.ndarray:
    """``(F - 3, J)``: each joint's jerk magnitude (m/s^3) at each third finite difference."""
    return np.linalg.norm(np.diff(world, n=3, axis=0) * fps**3, axis=-1)


def jerk(world: np.ndarray, fps: float) -> float:
    if len(world) < 4:
        return float("nan")
    return float(jerk_magnitudes(world, fps).mean())


#: Joint groups by name prefix, for reading a metric per body part: the legs, the trunk and the arms.
JOINT_GROUPS = {
    "legs": ("UpperLeg", "LowerLeg", "Foot", "Toes"),
    "trunk": ("Hips", "Spine", "Chest", "Neck", "Head"),
    "arms": ("Shoulder", "UpperArm", "LowerArm", "Hand"),
}


def joint_group_indices(joints: list[str]) -> dict[str, list[int]]:
    """Each of :data:`JOINT_GROUPS`' indices into ``joints``."""
    return {group: [j for j, n in enumerate(joints) if n.startswith(prefixes)] for group, prefixes in JOINT_GROUPS.items()}


def kinetic_features(world: np.ndarray, fps: float) -> np.ndarray:
    v = np.diff(world, axis=0) * fps
    a = np.diff(world, n=2, axis=0) * fps**2
    return np.concatenate([0.5 * (v**2).sum(-1).mean(0), np.linalg.norm(a, axis=-1).mean(0)])


def _sqrtm_psd(m: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh((m + m.T) / 2)
    return (v * np.sqrt(np.clip(w, 0, None))) @ v.T


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to the rows of ``a`` and ``b``; NaN when either holds a
    non-finite value or fewer than two rows (no covariance), instead of a LAPACK error."""
    if len(a) < 2 or len(b) < 2 or not (np.isfinite(a).all() and np.isfinite(b).all()):
        return float("nan")
    with np.errstate(over="ignore", invalid="ignore"):
        mu_a, mu_b = a.mean(0), b.mean(0)
        ca, cb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    if not (np.isfinite(ca).all() and np.isfinite(cb).all()):  # overflowing features of a diverged model
        return float("nan")
    try:
        s = _sqrtm_psd(ca)
        cross = np.sqrt(np.clip(np.linalg.eigvalsh(s @ cb @ s), 0, None)).sum()
    except np.linalg.LinAlgError:
        return float("nan")
    return float(((mu_a - mu_b) ** 2).sum() + np.trace(ca) + np.trace(cb) - 2 * cross)


def diversity(samples: np.ndarray) -> float:
    """``samples``: ``(S, F, J, 3)`` for the same controls."""
    if samples.shape[0] < 2:
        return float("nan")
    return float(np.linalg.norm(samples - samples.mean(0), axis=-1).mean() * np.sqrt(samples.shape[0] / (samples.shape[0] - 1)))


def similar_control_spread(poses: list[np.ndarray], roots: list[np.ndarray], controls: list[np.ndarray],
                           place, segment: int = 64, group: int = 3) -> dict:
    """How much real motion varies for similar controls: the reference for :func:`diversity`.

    Every clip (local poses ``(F, J, 3)``, root ``(F, 3)``, controls ``(F, C)``) is cut into non-overlapping
    ``segment``-frame pieces. Each piece is grouped with the ``group - 1`` pieces of *other* clips whose controls
    are nearest (RMS difference over the frames, each control channel divided by its spread); the group's
    poses are placed along the piece's own root (``place(poses, root)``) and scored with :func:`diversity`, as
    ``group`` samples of one control would be. Returns the mean spread (m) and the mean RMS control distance of
    the neighbours (in control standard deviations), which says how similar "similar" was.
    """
    pieces = [(i, s) for i, p in enumerate(poses) for s in range(0, len(p) - segment + 1, segment)]
    if len(pieces) < group or len({i for i, _ in pieces}) < 2:
        return {"spread_m": float("nan"), "control_distance": float("nan"), "pieces": len(pieces)}
    ctrl = np.stack([controls[i][s : s + segment] for i, s in pieces])
    ctrl = ctrl / np.maximum(ctrl.reshape(-1, ctrl.shape[-1]).std(0), 1e-9)
    flat = ctrl.reshape(len(pieces), -1)
    sq = (flat**2).sum(1)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * flat @ flat.T, 0) / segment)
    clip = np.array([i for i, _ in pieces])
    dist[clip[:, None] == clip[None, :]] = np.inf  # neighbours come from other clips
    spreads, gaps = [], []
    for q, (i, s) in enumerate(pieces):
        near = np.argsort(dist[q])[: group - 1]
        near = near[np.isfinite(dist[q, near])]
        root = roots[i][s : s + segment]
        group_worlds = [place(poses[i][s : s + segment], root)]
        group_worlds += [place(poses[pieces[n][0]][pieces[n][1] : pieces[n][1] + segment], root) for n in near]
        spreads.append(diversity(np.stack(group_worlds)))
        gaps.extend(dist[q, near])
    return {"spread_m": float(np.nanmean(spreads)), "control_distance": float(np.mean(gaps)), "pieces": len(pieces)}
