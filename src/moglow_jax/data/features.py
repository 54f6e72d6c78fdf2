"""MoGlow's locomotion features: local joint positions and the root's motion as the control.

Conventions (written down because everything downstream depends on them):

* World frame: Y up, metres (the BVH centimetres are divided by 100), ground plane ``y = 0``.
* Root (MoGlow's): the ``Hips`` joint projected on the ground, ``(x, z)``, smoothed over time with a Gaussian of
  standard deviation ``root_sigma_s`` seconds (0.2 s by default: 4 frames at 20 fps). Heading ``theta``: the
  horizontal perpendicular of the left-minus-right hip vector, ``forward = across × up = (-a_z, 0, a_x)``, smoothed
  with a Gaussian of standard deviation ``heading_sigma_s`` seconds (0.2 s); ``theta = atan2(forward_x,
  forward_z)``, unwrapped over time. Both are smoothed so that the step-by-step sway and surge of the hips stay
  in the pose, and the control carries only the path. ``root_ends``: at a clip's ends the Gaussian is
  renormalised over the frames there are (``"truncate"``), where the root lags the body, or the tracks are first
  extended by point reflection about their trend (``"reflect"``), so the root neither lags nor slows there.
* Local frame of a root: ``+Z`` is forward, ``+X`` is the character's left, ``+Y`` is up.
  ``world = R_y(theta) @ local + (x, 0, z)`` with ``R_y(theta) = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``.
* Pose of frame ``t``: the 21 moving joints in the local frame of root ``t``: ``(frames, 21, 3)``, 63 numbers,
  then the foot contacts ``(frames, 4)`` (heel and toe of the left foot, then of the right; 1 in contact, 0 not;
  :func:`foot_contacts`): D = 67.
* Control of frame ``t >= 1``: ``(lateral, forward, dtheta)``: the root displacement from ``t - 1`` to ``t``
  in the local frame of root ``t - 1`` (metres per frame, lateral positive to the left) and the change of
  heading (radians per frame, positive turns toward the left). ``c_0`` repeats ``c_1``
  (the motion before the first frame is unknown); integration starts from ``root[0]``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .bvh import BVH, forward_kinematics

CM_TO_M = 0.01

#: The joints whose ground contact is part of every frame, in this order: heel and toe of each foot.
CONTACT_JOINTS = ("Foot_L", "Toes_L", "Foot_R", "Toes_R")
#: A joint is in contact in a frame when it is lower than its threshold (metres above the floor) and its horizontal
#: speed (central differences) is below :data:`CONTACT_SPEED_MS`. In the capture the heel (ankle) joint sits
#: 11.7 cm and the toe joint 4.2 cm above the floor when planted; 95% of the slow frames are below these heights.
CONTACT_HEIGHT_M = {"Foot": 0.14, "Toes": 0.065}
CONTACT_SPEED_MS = 0.25


@dataclass(frozen=True)
class Skeleton:
    """Which joints make the pose, which give the heading, and how left and right pair up."""

    pose_joints: tuple[str, ...]
    hips: str = "Hips"
    left_hip: str = "UpperLeg_L"
    right_hip: str = "UpperLeg_R"

    @classmethod
    def from_bvh(cls, bvh: BVH, **kwargs) -> Skeleton:
        """All joints that are not End Sites, minus a top root that is not the hips (``joint_Root`` of the shared
        data), chosen by name whether it moves or not."""
        names = [j.name for j in bvh.joints if not j.end_site]
        hips = kwargs.get("hips", "Hips")
        if names and names[0] != hips and hips in names:
            names = names[1:]
        return cls(tuple(names), **kwargs)

    def mirror_order(self) -> np.ndarray:
        """Index of each pose joint's mirror partner (``_L`` <-> ``_R``; itself for the spine)."""
        idx = {n: i for i, n in enumerate(self.pose_joints)}
        swap = lambda n: n[:-2] + "_R" if n.endswith("_L") else (n[:-2] + "_L" if n.endswith("_R") else n)
        return np.array([idx[swap(n)] for n in self.pose_joints])


@dataclass(frozen=True)
class Features:
    """One clip in MoGlow's representation (float64, metres and radians, ``fps`` frames per second)."""

    poses: np.ndarray  # (F, J, 3) local joint positions
    root: np.ndarray  # (F, 3): x, z, theta
    controls: np.ndarray  # (F, 3): lateral, forward, dtheta per frame
    fps: float
    skeleton: Skeleton
    contacts: np.ndarray | None = None  # (F, 4) in {0, 1}, CONTACT_JOINTS order; None: not part of the pose

    @property
    def num_frames(self) -> int:
        return self.poses.shape[0]

    def pose_vectors(self) -> np.ndarray:
        """``(F, D)``: the joints' local coordinates, then the contacts (when present)."""
        flat = self.poses.reshape(self.num_frames, -1)
        return flat if self.contacts is None else np.concatenate([flat, self.contacts], axis=1)


def split_pose_vectors(x: np.ndarray, num_contacts: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Pose vectors ``(..., 3 J + num_contacts)`` to local joints ``(..., J, 3)`` and contacts ``(..., num_contacts)``
    (``None`` when ``num_contacts`` is 0); the inverse of :meth:`Features.pose_vectors`."""
    x = np.asarray(x)
    joints = x[..., : x.shape[-1] - num_contacts]
    if joints.shape[-1] % 3:
        raise ValueError(f"pose vectors of {x.shape[-1]} features with {num_contacts} contacts do not hold whole joints")
    joints = joints.reshape(x.shape[:-1] + (-1, 3))
    return joints, (x[..., x.shape[-1] - num_contacts :] if num_contacts else None)


def foot_contacts(world: np.ndarray, skeleton: Skeleton, fps: float) -> np.ndarray:
    """``(F, 4)`` contacts in {0, 1} of :data:`CONTACT_JOINTS` from world positions ``(F, J, 3)`` (metres, Y up):
    height below :data:`CONTACT_HEIGHT_M` and horizontal speed below :data:`CONTACT_SPEED_MS`."""
    idx = [skeleton.pose_joints.index(n) for n in CONTACT_JOINTS]
    p = world[:, idx]
    speed = np.linalg.norm(np.gradient(p[..., [0, 2]], axis=0), axis=-1) * fps if len(p) > 1 else np.zeros(p.shape[:2])
    height = np.array([CONTACT_HEIGHT_M[n.split("_")[0]] for n in CONTACT_JOINTS])
    return ((p[..., 1] < height) & (speed < CONTACT_SPEED_MS)).astype(np.float64)


def rot_y(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    o, z = np.ones_like(theta), np.zeros_like(theta)
    return np.moveaxis(np.array([[c, z, s], [z, o, z], [-s, z, c]]), (0, 1), (-2, -1))


def resample(positions: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear interpolation in time of ``(F, ...)`` arrays onto ``t_k = k / fps_out`` within the clip."""
    f = positions.shape[0]
    if abs(fps_in - fps_out) < 1e-6 * fps_out:
        return positions.copy()
    duration = (f - 1) / fps_in
    t = np.arange(int(np.floor(duration * fps_out + 1e-9)) + 1) / fps_out
    u = t * fps_in
    i0 = np.minimum(np.floor(u).astype(int), f - 1)
    i1 = np.minimum(i0 + 1, f - 1)
    w = (u - i0).reshape((-1,) + (1,) * (positions.ndim - 1))
    return positions[i0] * (1 - w) + positions[i1] * w


def gaussian_smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Smooth along axis 0 with a Gaussian, renormalised at the clip's ends (no padding artefacts)."""
    if sigma_frames <= 0:
        return x.copy()
    radius = int(np.ceil(3 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    f = x.shape[0]
    out = np.zeros_like(x)
    weight = np.zeros(f)
    for o, w in zip(range(-radius, radius + 1), k):
        lo, hi = max(0, -o), min(f, f - o)
        if lo >= hi:
            continue
        out[lo:hi] += w * x[lo + o : hi + o]
        weight[lo:hi] += w
    return out / weight.reshape((-1,) + (1,) * (x.ndim - 1))


def reflect_ends(x: np.ndarray, pad: int, about_trend: bool = False) -> np.ndarray:
    """``x (F, ...)`` extended by ``pad`` frames at each end (at most ``F - 1``) by point reflection,
    ``x[-k] = 2 a - x[k]``: a track at constant velocity goes on as it was, so a Gaussian over the extension neither
    lags nor slows at the ends. ``a`` is the end frame itself, or with ``about_trend`` the value at the end frame
    of the least-squares line through the ``pad + 1`` frames at that end, so that an oscillation about the trend
    (the hips' sway about their path) is mirrored about the trend instead of pinned to its last sample.
    ``(F + 2 pad, ...)``."""
    pad = min(pad, len(x) - 1)
    if pad < 1:
        return x.copy()

    def anchor(end: np.ndarray) -> np.ndarray:  # end[0] is the end frame, end[k] k frames inward
        if not about_trend:
            return end[:1]
        t = np.arange(len(end), dtype=float)
        flat = end.reshape(len(end), -1)
        slope = ((t - t.mean()) @ (flat - flat.mean(0))) / ((t - t.mean()) ** 2).sum()
        return (flat.mean(0) - slope * t.mean()).reshape((1,) + end.shape[1:])

    first, last = anchor(x[: pad + 1]), anchor(x[::-1][: pad + 1])
    return np.concatenate([2 * first - x[pad:0:-1], x, 2 * last - x[-2 : -pad - 2 : -1]])


#: How the root's Gaussians treat a clip's ends (FeatureSettings.root_ends).
ROOT_ENDS = ("reflect", "truncate")


def check_root_ends(ends: str) -> None:
    if ends not in ROOT_ENDS:
        raise ValueError(f"root_ends: expected one of {', '.join(ROOT_ENDS)}, got {ends!r}")


def smooth_track(x: np.ndarray, sigma_frames: float, ends: str = "truncate") -> np.ndarray:
    """:func:`gaussian_smooth` along axis 0, the ends first extended by :func:`reflect_ends` about the end's trend
    (``"reflect"``: the smoothed end keeps the hips' sway about it, as in the middle of a clip) or the kernel
    renormalised over the frames there are (``"truncate"``: near an end the mean leans inward, so a moving track
    lags and slows there)."""
    check_root_ends(ends)
    if ends == "truncate" or sigma_frames <= 0:
        return gaussian_smooth(x, sigma_frames)
    pad = max(0, min(len(x) - 1, int(np.ceil(3 * sigma_frames))))
    return gaussian_smooth(reflect_ends(x, pad, about_trend=True), sigma_frames)[pad : pad + len(x)]


def controls_from_root(root: np.ndarray) -> np.ndarray:
    """Per-frame controls ``(lateral, forward, dtheta)`` from a root trajectory ``(F, 3)`` (see module doc)."""
    f = root.shape[0]
    out = np.zeros((f, 3))
    if f < 2:
        return out
    d = np.stack([root[1:, 0] - root[:-1, 0], np.zeros(f - 1), root[1:, 1] - root[:-1, 1]], axis=-1)
    local = np.einsum("fba,fb->fa", rot_y(root[:-1, 2]), d)  # R^T d
    out[1:, 0] = local[:, 0]
    out[1:, 1] = local[:, 2]
    out[1:, 2] = root[1:, 2] - root[:-1, 2]
    out[0] = out[1]
    return out


def advance_root(root: np.ndarray, control) -> np.ndarray:
    """The root ``(3,)`` (x, z, heading) one frame on by ``control`` (lateral, forward, dtheta), the inverse of
    :func:`controls_from_root` for one frame."""
    theta = root[2]
    c, s = np.cos(theta), np.sin(theta)
    dx, dz = control[0], control[1]
    return np.array([root[0] + c * dx + s * dz, root[1] - s * dx + c * dz, theta + control[2]])


def integrate_controls(controls: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The root trajectory ``(F, 3)`` from controls and ``start = root[0]`` (``c_0`` is not used)."""
    f = controls.shape[0]
    root = np.zeros((f, 3))
    root[0] = start
    for t in range(1, f):
        root[t] = advance_root(root[t - 1], controls[t])
    return root


def world_positions(bvh: BVH, skeleton: Skeleton, fps: float | None = None) -> np.ndarray:
    """World positions of the pose joints in metres, resampled to ``fps``: ``(F, J, 3)``."""
    pos = forward_kinematics(bvh) * CM_TO_M
    idx = [bvh.names.index(n) for n in skeleton.pose_joints]
    pos = pos[:, idx]
    return resample(pos, bvh.fps, fps or bvh.fps)


@dataclass(frozen=True)
class FeatureSettings:
    """How clips become features: frame rate, the root's smoothing (Gaussian standard deviations in seconds; 0
    keeps the raw hips' projection or heading), how they treat a clip's ends (:data:`ROOT_ENDS`, :func:`smooth_track`)
    and whether the foot contacts are part of the pose."""

    fps: float = 20.0
    heading_sigma_s: float = 0.2
    root_sigma_s: float = 0.2
    contacts: bool = True
    root_ends: str = "truncate"

    def __post_init__(self):
        check_root_ends(self.root_ends)


#: MoGlow's features (the default everywhere).
DEFAULT_FEATURES = FeatureSettings()
#: The features of runs saved before the root's ground track was smoothed and contacts were added.
LEGACY_FEATURES = FeatureSettings(20.0, heading_sigma_s=0.125, root_sigma_s=0.0, contacts=False, root_ends="truncate")


def root_trajectory(world: np.ndarray, skeleton: Skeleton, fps: float, heading_sigma_s: float = 0.2,
                    root_sigma_s: float = 0.2, ends: str = "truncate") -> np.ndarray:
    """``(F, 3)``: root x, z (metres) and heading (radians), each smoothed with a Gaussian of the given standard
    deviation in seconds, the clip's ends treated as ``ends`` says (:func:`smooth_track`; see the module doc)."""
    names = skeleton.pose_joints
    hips = world[:, names.index(skeleton.hips)].copy()
    if root_sigma_s > 0:
        hips[:, [0, 2]] = smooth_track(hips[:, [0, 2]], root_sigma_s * fps, ends)
    across = world[:, names.index(skeleton.left_hip)] - world[:, names.index(skeleton.right_hip)]
    forward = np.stack([-across[:, 2], across[:, 0]], axis=-1)  # (x, z) of across × up
    forward = smooth_track(forward, heading_sigma_s * fps, ends)
    theta = np.unwrap(np.arctan2(forward[:, 0], forward[:, 1]))
    return np.stack([hips[:, 0], hips[:, 2], theta], axis=-1)


def featurise(world: np.ndarray, skeleton: Skeleton, settings: FeatureSettings = FeatureSettings()) -> Features:
    """Features from world joint positions ``(F, J, 3)`` in metres at ``settings.fps``."""
    fps = settings.fps
    root = root_trajectory(world, skeleton, fps, settings.heading_sigma_s, settings.root_sigma_s, settings.root_ends)
    offset = world - np.stack([root[:, 0], np.zeros(len(root)), root[:, 1]], axis=-1)[:, None, :]
    local = np.einsum("fba,fjb->fja", rot_y(root[:, 2]), offset)
    contacts = foot_contacts(world, skeleton, fps) if settings.contacts else None
    return Features(local, root, controls_from_root(root), fps, skeleton, contacts)


def bvh_features(bvh: BVH, settings: FeatureSettings = FeatureSettings(), skeleton: Skeleton | None = None) -> Features:
    skeleton = skeleton or Skeleton.from_bvh(bvh)
    return featurise(world_positions(bvh, skeleton, settings.fps), skeleton, settings)


def reconstruct(features: Features, start=None) -> np.ndarray:
    """World joint positions ``(F, J, 3)`` by integrating the controls from ``start`` (default ``root[0]``)
    and placing the local poses: the inverse of :func:`featurise`."""
    root = integrate_controls(features.controls, features.root[0] if start is None else np.asarray(start))
    return place_poses(features.poses, root)


def place_poses(poses: np.ndarray, root: np.ndarray) -> np.ndarray:
    """World positions from local poses ``(F, J, 3)`` and a root trajectory ``(F, 3)``."""
    world = np.einsum("fab,fjb->fja", rot_y(root[:, 2]), poses)
    return world + np.stack([root[:, 0], np.zeros(len(root)), root[:, 1]], axis=-1)[:, None, :]


# -------------------------------------------------------------------------------------- augmentation


def mirror(features: Features) -> Features:
    """Reflect across the character's sagittal plane: local ``x -> -x`` with ``_L``/``_R`` swapped; the
    world trajectory is reflected across ``x = 0`` (``theta -> -theta``); lateral motion and heading change
    flip sign. Applied twice it is the identity."""
    order = features.skeleton.mirror_order()
    poses = features.poses[:, order] * np.array([-1.0, 1.0, 1.0])
    root = features.root * np.array([-1.0, 1.0, -1.0])
    controls = features.controls * np.array([-1.0, 1.0, -1.0])
    contacts = None if features.contacts is None else features.contacts[:, [2, 3, 0, 1]]  # left <-> right foot
    return replace(features, poses=poses, root=root, controls=controls, contacts=contacts)


def time_reverse(features: Features) -> Features:
    """Frames in reverse order (the character walks backwards along the reversed path); the controls are
    recomputed from the reversed root trajectory. Applied twice it is the identity."""
    root = features.root[::-1].copy()
    contacts = None if features.contacts is None else features.contacts[::-1].copy()
    return replace(features, poses=features.poses[::-1].copy(), root=root, controls=controls_from_root(root),
                   contacts=contacts)


#: Parent of each pose joint of the Bandai-Namco skeleton (``None`` for the hips), for drawing bones.
BANDAI_PARENTS = {
    "Hips": None, "Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck",
    "Shoulder_L": "Chest", "UpperArm_L": "Shoulder_L", "LowerArm_L": "UpperArm_L", "Hand_L": "LowerArm_L",
    "Shoulder_R": "Chest", "UpperArm_R": "Shoulder_R", "LowerArm_R": "UpperArm_R", "Hand_R": "LowerArm_R",
    "UpperLeg_L": "Hips", "LowerLeg_L": "UpperLeg_L", "Foot_L": "LowerLeg_L", "Toes_L": "Foot_L",
    "UpperLeg_R": "Hips", "LowerLeg_R": "UpperLeg_R", "Foot_R": "LowerLeg_R", "Toes_R": "Foot_R",
}


def parent_indices(joint_names) -> list[int]:
    names = list(joint_names)
    return [-1 if BANDAI_PARENTS.get(n) is None else names.index(BANDAI_PARENTS[n]) for n in names]
