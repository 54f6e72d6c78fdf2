"""Foot locking: keep each foot still while it is in contact with the ground, in JAX.

Input: world joint positions ``(F, J, 3)`` (metres, Y up) at ``fps`` and the per-frame contacts ``(F, 4)`` of
:data:`~moglow_jax.data.features.CONTACT_JOINTS` (heel and toe of the left foot, then the right), as a MoGlow
model samples them (or, for a model without contacts, as :func:`~moglow_jax.data.features.foot_contacts` finds
them in the positions). Per foot:

1. **Pins.** Breaks of up to ``max_gap_frames`` in a contact are filled and contacts shorter than
   ``min_contact_frames`` dropped (a sample's contacts flicker); then every run of contact frames of a joint
   (heel or toe) gets a pin: the joint's mean ground position ``(x, z)`` over the run.
2. **Hold.** In a run the joint follows its own ground track, each frame's step shortened to at most
   ``max_contact_speed_ms`` and the result kept within ``pin_radius_m`` of the pin: ``h(t) = pin + clamp_r(h(t-1) +
   limit(p(t) - p(t-1)) - pin)``, starting from ``h(a) = pin + clamp_r(p(a) - pin)``; the correction is ``c = h - p``.
   A captured foot rolling over its sole moves 0.5-2 cm about its pin at under 0.15 m/s (99% of the capture's toe
   contacts), so clean capture is moved by at most what exceeds those bounds, while a sliding foot is held.
   Outside a run the correction at the run's nearest frame fades out linearly over ``blend_frames`` frames,
   ``w(t) c(edge)``: a swinging foot is moved only by what its contact needed. The foot's correction is
   ``delta = c_toe + (1 - w_toe) c_heel``: the toe, the pivot the foot rolls over, has priority, the heel counts
   where the toe is not down. The ankle and the toe are translated by ``delta`` together (the foot is moved
   rigidly, so its bone keeps its length, and heights are unchanged: the heel lifts while the toe stays).
3. **Reach.** Where the moved ankle is farther from the hip than the thigh and shin can reach, the whole body
   above the feet is shifted toward it, horizontally, by at most ``max_root_shift_m`` (smoothed over time, so the
   root path is changed by a bounded, smooth amount); an ankle still out of reach is pulled back onto the reach
   sphere (that foot slides there; the frames are counted).
4. **Knee.** Two-bone inverse kinematics places the knee so that the thigh and the shin keep, frame by frame,
   the lengths they have in the input, in the plane of the input's knee bend.

The joints' rotations for a BVH file then come from the rig's inverse kinematics
(:mod:`moglow_jax.synthesis.inverse_kinematics`) applied to the locked positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..data.bones import two_bone_knee
from ..data.features import CONTACT_JOINTS, Skeleton, foot_contacts, gaussian_smooth

#: Per foot: hip, knee, ankle (heel) and toe joints, and the indices of its heel and toe in ``CONTACT_JOINTS``.
LEGS = {side: (f"UpperLeg_{side}", f"LowerLeg_{side}", f"Foot_{side}", f"Toes_{side}",
               CONTACT_JOINTS.index(f"Foot_{side}"), CONTACT_JOINTS.index(f"Toes_{side}")) for side in ("L", "R")}


PAD_FRAMES = 128


@dataclass(frozen=True)
class LockSettings:
    blend_frames: int = 4  # frames over which a contact's correction fades in before it and out after it
    pin_radius_m: float = 0.01  # a contact joint is held within this of its pin
    max_contact_speed_ms: float = 0.2  # and moves at most this fast while in contact
    max_gap_frames: int = 2  # a break in a contact this short is filled (sampled contacts flicker)
    min_contact_frames: int = 2  # a contact shorter than this, after filling, is dropped
    max_root_shift_m: float = 0.05  # the most the body above the feet may move to let a foot reach its pin
    root_shift_sigma_s: float = 0.1  # Gaussian smoothing of that shift over time (seconds)


def clean_contacts(contacts: np.ndarray, max_gap: int, min_length: int) -> np.ndarray:
    """Contacts ``(F, K)`` in {0, 1} with breaks of at most ``max_gap`` frames filled and runs shorter than
    ``min_length`` frames removed, per joint."""
    out = np.asarray(contacts) > 0.5
    for j in range(out.shape[1]):
        for value, limit in ((False, max_gap), (True, min_length - 1)):  # fill short gaps, then drop short runs
            c = out[:, j]
            edges = np.flatnonzero(np.diff(np.concatenate([[False], c == value, [False]]).astype(int)))
            for a, b in zip(edges[::2], edges[1::2]):
                if b - a <= limit and (value or (a > 0 and b < len(c))):  # a gap must lie between two contacts
                    c[a:b] = not value
    return out.astype(np.float64)


def contact_weights(contacts: np.ndarray, blend_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Per contact joint: the blend weight ``(F, K)`` and the index of the run each frame is weighted toward
    ``(F, K)`` (-1: none). Runs are maximal stretches of frames with contact; weights ramp linearly outside them."""
    contacts = np.asarray(contacts) > 0.5
    f, k = contacts.shape
    weight, run = np.zeros((f, k)), np.full((f, k), -1)
    for j in range(k):
        c = contacts[:, j]
        starts = np.flatnonzero(c & ~np.concatenate([[False], c[:-1]]))
        ends = np.flatnonzero(c & ~np.concatenate([c[1:], [False]]))
        for r, (a, b) in enumerate(zip(starts, ends)):
            for t in range(max(0, a - blend_frames), min(f, b + blend_frames + 1)):
                gap = a - t if t < a else (t - b if t > b else 0)
                w = 1.0 - gap / (blend_frames + 1)
                if w > weight[t, j]:
                    weight[t, j], run[t, j] = w, r
    return weight, run


def _clamp(v: np.ndarray, length: float) -> np.ndarray:
    """Vectors ``(..., 2)`` shortened to at most ``length``."""
    size = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, length / np.maximum(size, 1e-12))


def _corrections(positions: np.ndarray, contacts: np.ndarray, weight: np.ndarray, run: np.ndarray,
                 radius: float, max_step: float) -> np.ndarray:
    """``(F, K, 2)``: each contact joint's horizontal correction ``(x, z)`` (module doc, step 2) for positions
    ``(F, K, 3)``, contacts ``(F, K)`` and the blend weights and runs of :func:`contact_weights`."""
    f, k = run.shape
    out = np.zeros((f, k, 2))
    for j in range(k):
        c = np.asarray(contacts[:, j]) > 0.5
        starts = np.flatnonzero(c & ~np.concatenate([[False], c[:-1]]))
        ends = np.flatnonzero(c & ~np.concatenate([c[1:], [False]]))
        ground = positions[:, j][:, [0, 2]]
        for r, (a, b) in enumerate(zip(starts, ends)):
            track = ground[a : b + 1]
            pin = track.mean(0)
            held = np.empty_like(track)
            held[0] = pin + _clamp(track[0] - pin, radius)
            steps = _clamp(np.diff(track, axis=0), max_step)
            for t in range(1, len(track)):
                held[t] = pin + _clamp(held[t - 1] + steps[t - 1] - pin, radius)
            held = held - track
            out[a : b + 1, j] = held
            near = np.flatnonzero(run[:, j] == r)
            before, after = near[near < a], near[near > b]
            out[before, j] = weight[before, j, None] * held[0]
            out[after, j] = weight[after, j, None] * held[-1]
    return out


@jax.jit
def _solve(world, delta, shift, leg_index):
    """Move each foot by its ``delta`` (``(2, F, 3)``), the rest of the body by ``shift`` (``(F, 3)``), and solve
    the knees. ``leg_index``: ``(2, 4)`` joint indices (hip, knee, ankle, toe) per leg."""
    out = world + shift[:, None, :]
    unreachable = []
    for leg in range(2):
        hip_i, knee_i, ankle_i, toe_i = (leg_index[leg, n] for n in range(4))
        hip, knee, ankle = world[:, hip_i], world[:, knee_i], world[:, ankle_i]
        thigh = jnp.linalg.norm(knee - hip, axis=-1)
        shin = jnp.linalg.norm(ankle - knee, axis=-1)
        new_hip = hip + shift
        target = ankle + delta[leg]
        # The ankle must stay within the leg's reach, [|thigh - shin|, thigh + shin] from the hip; a leg already
        # straighter (or more folded) than that in the input keeps its own extent: locking never forces a leg.
        raw = jnp.linalg.norm(ankle - hip, axis=-1)
        reach = jnp.maximum(0.9999 * (thigh + shin), raw)
        fold = jnp.minimum(1.0001 * jnp.abs(thigh - shin), raw)
        offset = target - new_hip
        dist = jnp.linalg.norm(offset, axis=-1)
        too_far = (dist > reach) | (dist < fold)
        target = new_hip + offset * (jnp.clip(dist, fold, reach) / jnp.maximum(dist, 1e-12))[:, None]
        moved = target - ankle  # the foot's actual translation
        out = out.at[:, ankle_i].set(target)
        out = out.at[:, toe_i].set(world[:, toe_i] + moved)
        changed = (jnp.linalg.norm(moved - shift, axis=-1) > 0)[:, None]  # a leg not locked keeps its own knee
        out = out.at[:, knee_i].set(jnp.where(changed, two_bone_knee(new_hip, knee + shift, target, thigh, shin, jnp),
                                              knee + shift))
        unreachable.append(too_far & changed[:, 0])
    return out, jnp.stack(unreachable)


def lock_feet(world, joints, fps: float, contacts=None, settings: LockSettings = LockSettings()) -> tuple[np.ndarray, dict]:
    """Locked positions ``(F, J, 3)`` and a report (root shift, bone lengths, frames left unreachable).

    ``joints``: the names of the ``J`` joints (they must include both legs' hip, knee, foot and toe joints);
    ``contacts``: ``(F, 4)`` in :data:`CONTACT_JOINTS` order, default: found in ``world`` by the data's rule."""
    world = np.asarray(world, np.float64)
    joints = list(joints)
    missing = [n for leg in LEGS.values() for n in leg[:4] if n not in joints]
    if world.ndim != 3 or world.shape[1:] != (len(joints), 3):
        raise ValueError(f"lock_feet: positions must have shape (frames, {len(joints)}, 3), got {world.shape}")
    if missing:
        raise ValueError(f"lock_feet: the skeleton has no joint(s) {missing} (needs both legs' hip, knee, foot and toe)")
    if contacts is None:
        contacts = foot_contacts(world, Skeleton(tuple(joints)), fps)
    contacts = np.asarray(contacts, np.float64)
    if contacts.shape != (len(world), len(CONTACT_JOINTS)):
        raise ValueError(f"lock_feet: contacts must have shape ({len(world)}, {len(CONTACT_JOINTS)}), got {contacts.shape}")
    contacts = clean_contacts(contacts, settings.max_gap_frames, settings.min_contact_frames)
    contact_pos = world[:, [joints.index(n) for n in CONTACT_JOINTS]]
    weight, run = contact_weights(contacts, settings.blend_frames)
    correction = _corrections(contact_pos, contacts, weight, run, settings.pin_radius_m,
                              settings.max_contact_speed_ms / fps)
    delta = np.zeros((2, len(world), 3))
    index = np.zeros((2, 4), np.int32)
    for leg, names in enumerate(LEGS.values()):
        heel, toe = names[4], names[5]
        # The toe has priority: it is the pivot the foot rolls over, so where it is planted it is pinned exactly.
        delta[leg][:, [0, 2]] = correction[:, toe] + (1.0 - weight[:, toe])[:, None] * correction[:, heel]
        index[leg] = [joints.index(n) for n in names[:4]]
    shift = _root_shift(world, delta, index, settings, fps)
    for leg, names in enumerate(LEGS.values()):  # a foot moves with the body as far as it is not pinned
        delta[leg] += (1.0 - np.minimum(1.0, weight[:, names[4]] + weight[:, names[5]]))[:, None] * shift
    # Frames padded (edge values, cropped after) to a multiple of PAD_FRAMES: clips of many lengths share a few
    # compiled programs.
    f = len(world)
    pad = [(0, -f % PAD_FRAMES)]
    padded = [np.pad(world, pad + [(0, 0), (0, 0)], mode="edge"), np.pad(delta, [(0, 0)] + pad + [(0, 0)], mode="edge"),
              np.pad(shift, pad + [(0, 0)], mode="edge")]
    with _x64():  # a nearly straight knee is ill-conditioned: solve in float64
        locked, unreachable = _solve(*(jnp.asarray(a) for a in padded), jnp.asarray(index))
        locked, unreachable = np.asarray(locked, np.float64)[:f], np.asarray(unreachable)[:, :f]
    return locked, lock_report(world, locked, joints, shift, unreachable)


def _x64():
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # pragma: no cover

    return enable_x64()


def _root_shift(world, delta, index, settings: LockSettings, fps: float) -> np.ndarray:
    """The horizontal shift ``(F, 3)`` of the body above the feet that lets each moved ankle be reached, at most
    ``max_root_shift_m`` long, smoothed over time."""
    need = np.zeros((len(world), 3))
    for leg in range(2):
        hip, knee, ankle = (world[:, index[leg, n]] for n in range(3))
        reach = 0.999 * (np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1))
        offset = (ankle + delta[leg] - hip) * np.array([1.0, 0.0, 1.0])
        vertical = (ankle - hip)[:, 1]
        horizontal_reach = np.sqrt(np.maximum(reach**2 - vertical**2, 0.0))
        dist = np.linalg.norm(offset, axis=-1)
        raw = np.linalg.norm((ankle - hip) * np.array([1.0, 0.0, 1.0]), axis=-1)
        excess = np.maximum(dist - np.maximum(horizontal_reach, raw), 0.0)  # only what the correction adds
        need += offset / np.maximum(dist, 1e-9)[:, None] * excess[:, None]
    shift = gaussian_smooth(need, settings.root_shift_sigma_s * fps)
    length = np.linalg.norm(shift, axis=-1, keepdims=True)
    return shift * np.minimum(1.0, settings.max_root_shift_m / np.maximum(length, 1e-12))


def lock_report(raw: np.ndarray, locked: np.ndarray, joints, shift: np.ndarray, unreachable: np.ndarray) -> dict:
    """What locking changed: the root path's largest shift (m), the largest relative change of any leg bone's
    length against the input's in the same frame, and the frames where a pin was out of reach."""
    stretch = 0.0
    for names in LEGS.values():
        for a, b in zip(names[:3], names[1:4]):
            i, j = joints.index(a), joints.index(b)
            before = np.linalg.norm(raw[:, j] - raw[:, i], axis=-1)
            after = np.linalg.norm(locked[:, j] - locked[:, i], axis=-1)
            stretch = max(stretch, float(np.max(np.abs(after - before) / np.maximum(before, 1e-9))))
    hips = joints.index("Hips") if "Hips" in joints else 0
    return {"root_shift_max_m": float(np.linalg.norm(locked[:, hips] - raw[:, hips], axis=-1).max()),
            "bone_stretch_max": stretch, "unreachable_frames": int(unreachable.any(axis=0).sum()),
            "mean_root_shift_m": float(np.linalg.norm(shift, axis=-1).mean())}
