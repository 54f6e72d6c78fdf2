"""Foot locking frame by frame, causally: what a live character's feet do while they are in contact.

The offline locker (:mod:`moglow_jax.synthesis.foot_locking`) sees a whole clip: it pins a contact at its mean
position and fades corrections in before a contact. Live, only the frames so far are known, so per contact joint
(:data:`~moglow_jax.data.features.CONTACT_JOINTS`: heel and toe of each foot):

1. **Contact.** The model's sampled contact (or, for a model without contacts, the joint's height and backward
   speed under the thresholds of :func:`~moglow_jax.data.features.foot_contacts`). A contact starts after
   ``min_contact_frames`` consecutive contact frames and ends after ``release_frames`` consecutive frames
   without one (a sample's contacts flicker).
2. **Hold.** At a contact's start the pin is where the joint is shown (its position plus any correction still
   fading from the last contact, so nothing jumps); then, as offline, ``h(t) = pin + clamp_r(h(t-1) +
   limit(p(t) - p(t-1)) - pin)`` with the same speed bound and twice the radius (the pin is the contact's first
   position, not its centre), and the correction is ``c = h - p`` (ground x, z).
3. **Release.** After the contact the correction fades out linearly over ``blend_frames`` frames.
4. **Feet and knees.** Per foot ``delta = c_toe + (1 - w_toe) c_heel`` (``w_toe`` 1 in contact, fading after) moves
   the ankle, the toe and the joints below it together; an ankle the leg cannot reach is pulled back onto the reach
   (that foot slides); the knee is placed by two-bone inverse kinematics keeping the frame's thigh and shin lengths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.bones import two_bone_knee
from ..data.features import CONTACT_HEIGHT_M, CONTACT_JOINTS, CONTACT_SPEED_MS
from ..synthesis.foot_locking import LockSettings


@dataclass(frozen=True)
class OnlineLockSettings:
    # Twice the offline radius: a causal pin sits where the contact started, not at its centre, and a captured foot
    # rolls 0.5-2 cm about its centre (with 2 cm, clean capture moves by at most 3 cm, 0.5 cm in 99% of frames).
    pin_radius_m: float = 2 * LockSettings.pin_radius_m
    max_contact_speed_ms: float = LockSettings.max_contact_speed_ms
    blend_frames: int = LockSettings.blend_frames
    min_contact_frames: int = LockSettings.min_contact_frames
    release_frames: int = 2


def _clamp(v: np.ndarray, length: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= length else v * (length / n)


def _descendants(parents, root: int) -> list[int]:
    out = [root]
    for j, p in enumerate(parents):  # parents precede children in the capture's order; loop until closed
        if p in out and j not in out:
            out.append(j)
    return out


class OnlineFootLock:
    """Causal foot locking of one character's frames ``(J, 3)`` (world, metres, Y up) at ``fps`` (module doc).

    A skeleton without the capture's leg joints (``UpperLeg_S``, ``LowerLeg_S``, ``Foot_S``, ``Toes_S``) is passed
    through unchanged.
    """

    def __init__(self, joints, parents, fps: float, settings: OnlineLockSettings = OnlineLockSettings()):
        joints = list(joints)
        self.fps, self.settings = float(fps), settings
        names = [tuple(f"{part}_{side}" for part in ("UpperLeg", "LowerLeg", "Foot", "Toes")) for side in ("L", "R")]
        self.enabled = all(n in joints for leg in names for n in leg)
        self.contact_index = [joints.index(n) for n in CONTACT_JOINTS] if self.enabled else []
        self.heights = np.array([CONTACT_HEIGHT_M[n.split("_")[0]] for n in CONTACT_JOINTS])
        self.legs = [tuple(joints.index(n) for n in leg) for leg in names] if self.enabled else []
        self.moved = [_descendants(parents, ankle) for _, _, ankle, _ in self.legs]
        self.reset()

    def reset(self) -> None:
        k = len(CONTACT_JOINTS)
        self.on = np.zeros(k, bool)
        self._streak = np.zeros(k, int)  # consecutive frames of contact (> 0) or of none (< 0)
        self._pin = np.zeros((k, 2))
        self._held = np.zeros((k, 2))
        self._edge = np.zeros((k, 2))  # the correction when the contact ended
        self._since = np.full(k, 10**6)  # frames since a contact ended
        self._correction = np.zeros((k, 2))
        self._previous: np.ndarray | None = None

    def __call__(self, world: np.ndarray, contacts: np.ndarray | None = None) -> tuple[np.ndarray, list[int]]:
        """The locked frame ``(J, 3)`` and the contact joints (indices into ``CONTACT_JOINTS``) whose contact
        started at this frame (where a footprint is left)."""
        world = np.asarray(world, np.float64)
        if not self.enabled:
            return world, []
        ground = world[self.contact_index][:, [0, 2]]
        previous = ground if self._previous is None else self._previous
        if contacts is None:
            speed = np.linalg.norm(ground - previous, axis=-1) * self.fps
            contacts = (world[self.contact_index, 1] < self.heights) & (speed < CONTACT_SPEED_MS)
        flags = np.asarray(contacts, np.float64) > 0.5
        s = self.settings
        self._streak = np.where(flags, np.maximum(self._streak, 0) + 1, np.minimum(self._streak, 0) - 1)
        started = []
        for k in range(len(flags)):
            if not self.on[k] and self._streak[k] >= s.min_contact_frames:
                self.on[k] = True
                self._pin[k] = self._held[k] = ground[k] + self._correction[k]  # the correction carries on
                started.append(k)
                continue
            if self.on[k] and -self._streak[k] >= s.release_frames:
                self.on[k] = False
                self._edge[k], self._since[k] = self._correction[k], 0
            if self.on[k]:
                step = _clamp(ground[k] - previous[k], s.max_contact_speed_ms / self.fps)
                self._held[k] = self._pin[k] + _clamp(self._held[k] + step - self._pin[k], s.pin_radius_m)
                self._correction[k] = self._held[k] - ground[k]
            else:
                self._since[k] += 1
                self._correction[k] = self._weight(k) * self._edge[k]
        self._previous = ground
        return self._move_feet(world), started

    def _weight(self, k: int) -> float:
        """1 in contact, fading linearly to 0 over ``blend_frames`` after it."""
        if self.on[k]:
            return 1.0
        return max(0.0, 1.0 - self._since[k] / max(self.settings.blend_frames, 1))

    def _move_feet(self, world: np.ndarray) -> np.ndarray:
        out = world.copy()
        for side, ((hip, knee, ankle, _toe), moved) in enumerate(zip(self.legs, self.moved)):
            heel_k, toe_k = 2 * side, 2 * side + 1
            d = self._correction[toe_k] + (1.0 - self._weight(toe_k)) * self._correction[heel_k]
            if not np.any(d):
                continue
            thigh = np.linalg.norm(world[knee] - world[hip])
            shin = np.linalg.norm(world[ankle] - world[knee])
            shift = np.array([d[0], 0.0, d[1]])
            target = world[ankle] + shift
            reach = 0.999 * (thigh + shin)
            offset = target - world[hip]
            if np.linalg.norm(offset) > reach:  # out of reach: onto the reach, the foot slides there
                shift = world[hip] + offset * (reach / np.linalg.norm(offset)) - world[ankle]
            out[moved] = world[moved] + shift
            out[knee] = two_bone_knee(world[hip], world[knee], out[ankle], thigh, shin)
        return out
