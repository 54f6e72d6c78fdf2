"""Bone lengths: measure how far a motion's bones stretch, and put a motion on fixed bone lengths.

A bone joins a pose joint ``j`` to its parent ``parents[j]`` (``-1`` for the root, which has no bone). Positions are
``(..., F, J, 3)`` in metres (local or world: lengths do not depend on where the figure stands).

:func:`make_rigid` keeps every bone's direction and sets its length: walking the hierarchy from the root,
``q_j = q_parent + L_j (p_j - p_parent) / |p_j - p_parent|``, so the root stays where it is and each joint moves by
the length errors of the bones above it; given the legs (:func:`leg_chains`), each toe stays where it is and the
ankle and knee are placed by inverse kinematics, so that a planted foot stays planted. A model that outputs joint
positions (MoGlow does) stretches its bones by a few centimetres; the capture's bones keep their lengths to under
2 mm.
"""

from __future__ import annotations

import numpy as np

#: A frame counts as stretched when one of its bones is this much off its reference length.
STRETCH_M = 0.02


def _order(parents) -> list[int]:
    """The joints ordered so that each parent comes before its children; a cycle or a bad index is an error."""
    parents = list(parents)
    done, order = set(), []
    while len(order) < len(parents):
        ready = [j for j, p in enumerate(parents) if j not in done and (p < 0 or p in done)]
        if not ready:
            raise ValueError(f"bones: the parents {parents} do not form a tree rooted at a joint with parent -1")
        order += ready
        done.update(ready)
    return order


def bone_lengths(positions: np.ndarray, parents) -> np.ndarray:
    """``(..., F, J)``: each joint's distance to its parent (NaN for the root)."""
    positions = np.asarray(positions, np.float64)
    parents = np.asarray(parents)
    if positions.shape[-2:] != (len(parents), 3):
        raise ValueError(f"bones: positions must have shape (..., frames, {len(parents)}, 3), got {positions.shape}")
    has = parents >= 0
    out = np.full(positions.shape[:-1], np.nan)
    out[..., has] = np.linalg.norm(positions[..., has, :] - positions[..., parents[has], :], axis=-1)
    return out


def reference_lengths(positions: np.ndarray, parents) -> np.ndarray:
    """``(J,)``: each bone's median length over every frame of ``positions`` (NaN for the root)."""
    lengths = bone_lengths(positions, parents)
    return np.median(lengths.reshape(-1, lengths.shape[-1]), axis=0)


def leg_chains(joints) -> list[tuple[int, int, int, int]]:
    """``(hip, knee, ankle, toe)`` joint indices of each leg whose joints are named ``UpperLeg_S``, ``LowerLeg_S``,
    ``Foot_S`` and ``Toes_S`` (the capture's names)."""
    joints = list(joints)
    names = [tuple(f"{part}_{side}" for part in ("UpperLeg", "LowerLeg", "Foot", "Toes")) for side in ("L", "R")]
    return [tuple(joints.index(n) for n in leg) for leg in names if all(n in joints for n in leg)]


def two_bone_knee(hip, knee, ankle, thigh, shin, xp=np):
    """Knee position for ``ankle`` at distances ``thigh`` from ``hip`` and ``shin`` from the ankle, bending in the
    plane of the input knee (all ``(..., 3)``; lengths ``(...)``); ``xp``: numpy or jax.numpy."""
    d_vec = ankle - hip
    d = xp.maximum(xp.linalg.norm(d_vec, axis=-1), 1e-9)
    u = d_vec / d[..., None]
    along = xp.clip((thigh**2 - shin**2 + d**2) / (2 * d), -thigh, thigh)
    height = xp.sqrt(xp.maximum(thigh**2 - along**2, 0.0))
    bend = (knee - hip) - xp.sum((knee - hip) * u, -1, keepdims=True) * u
    bend = bend / xp.maximum(xp.linalg.norm(bend, axis=-1, keepdims=True), 1e-9)
    return hip + along[..., None] * u + height[..., None] * bend


def make_rigid(positions: np.ndarray, parents, lengths: np.ndarray, legs=()) -> np.ndarray:
    """``positions`` with every bone at ``lengths[j]`` (``(J,)``, metres; the root's entry is ignored), directions
    kept. A zero-length input bone keeps its parent's position plus ``lengths[j]`` along +Y.

    ``legs`` (``(hip, knee, ankle, toe)``, :func:`leg_chains`; the toe a child of the ankle): the toe keeps its input
    position, the ball of the foot a planted foot stands on, and the ankle sits the foot's length from it along the
    input's foot direction, where the leg can reach it (an ankle out of reach is pulled onto the reach along its
    direction from the hip, and the toe follows it); the knee is placed by two-bone inverse kinematics in the plane
    of the input's knee bend. The joints below a toe hang from it, directions kept."""
    positions = np.asarray(positions, np.float64)
    parents = list(parents)
    lengths = np.asarray(lengths, np.float64)
    if lengths.shape != (len(parents),):
        raise ValueError(f"bones: lengths must have shape ({len(parents)},), got {lengths.shape}")
    bone_lengths(positions[..., :1, :, :] if positions.ndim >= 3 else positions[None], parents)  # checks the shape
    by_ankle = {ankle: (hip, knee, toe) for hip, knee, ankle, toe in legs}
    placed = {j for _, knee, _, toe in legs for j in (knee, toe)}
    out = positions.copy()
    up = np.array([0.0, 1.0, 0.0])
    for j in _order(parents):
        p = parents[j]
        if p < 0 or j in placed:  # a leg's knee and toe are placed with its ankle
            continue
        if not np.isfinite(lengths[j]) or lengths[j] < 0:
            raise ValueError(f"bones: the length of bone {j} must be finite and >= 0, got {lengths[j]}")
        if j in by_ankle:
            hip, knee, toe = by_ankle[j]
            thigh, shin, foot = lengths[knee], lengths[j], lengths[toe]
            heel = positions[..., j, :] - positions[..., toe, :]
            size = np.linalg.norm(heel, axis=-1, keepdims=True)
            target = positions[..., toe, :] + foot * np.where(size > 1e-12, heel / np.maximum(size, 1e-12), up)
            offset = target - out[..., hip, :]
            dist = np.linalg.norm(offset, axis=-1, keepdims=True)
            reach = np.clip(dist, 1.0001 * abs(thigh - shin), 0.9999 * (thigh + shin))
            out[..., j, :] = out[..., hip, :] + offset * reach / np.maximum(dist, 1e-12)
            out[..., toe, :] = positions[..., toe, :] + (out[..., j, :] - target)
            out[..., knee, :] = two_bone_knee(out[..., hip, :], positions[..., knee, :], out[..., j, :], thigh, shin)
            continue
        d = positions[..., j, :] - positions[..., p, :]
        size = np.linalg.norm(d, axis=-1, keepdims=True)
        unit = np.where(size > 1e-12, d / np.maximum(size, 1e-12), up)
        out[..., j, :] = out[..., p, :] + lengths[j] * unit
    return out


def stretch(positions, parents, lengths: np.ndarray | None = None) -> dict:
    """How far the bones of one motion ``(F, J, 3)`` (or several: ``(..., F, J, 3)`` or a list of motions) are off
    their reference lengths (default: each motion's own median lengths): the 99th percentile and the largest
    deviation over bones and frames (m), and the share of frames with a bone more than :data:`STRETCH_M` off."""
    if isinstance(positions, list | tuple):
        motions = [np.asarray(m, np.float64) for m in positions]
    else:
        positions = np.asarray(positions, np.float64)
        motions = positions.reshape((-1,) + positions.shape[-3:])
    devs = []
    for m in motions:
        ref = reference_lengths(m, parents) if lengths is None else np.asarray(lengths, np.float64)
        devs.append(np.abs(bone_lengths(m, parents) - ref)[:, np.asarray(parents) >= 0])
    dev = np.concatenate(devs)
    return {"bone_dev_p99_m": float(np.percentile(dev, 99)), "bone_dev_max_m": float(dev.max()),
            "bone_stretched_frames": float((dev.max(axis=1) > STRETCH_M).mean())}
