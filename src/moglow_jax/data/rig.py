"""The capture's BVH rig, saved with a run so that generated motion can be written back onto it.

A :class:`Rig` holds what a BVH file's HIERARCHY says (joint names, parents, offsets, channel orders, End
Sites, in file order), the channel values of the joints that the features do not drive (the static top
root, and the position channels of joints other than the trajectory joint, which hold constants in the
shared data), the file's units (``units_per_metre``: 100 for centimetres) and frame rate, and which joints
make the model's pose (``pose_joints``, in the pose vector's order). A run stores it as ``rig.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bvh import BVH, Joint

RIG_FILE = "rig.json"


class RigError(ValueError):
    """A rig that cannot be saved, read or used (the message names the file or the joint)."""


@dataclass(frozen=True)
class Rig:
    joints: tuple[Joint, ...]
    static_values: tuple[float, ...]  # one value per channel of the hierarchy, in file channel order
    units_per_metre: float
    fps: float
    pose_joints: tuple[str, ...]
    trajectory_joint: str = "Hips"

    def __post_init__(self):
        names = [j.name for j in self.joints if not j.end_site]
        missing = [n for n in self.pose_joints if n not in names]
        if missing:
            raise RigError(f"rig: pose joints {missing} are not in the hierarchy ({names})")
        if self.trajectory_joint not in self.pose_joints:
            raise RigError(f"rig: the trajectory joint {self.trajectory_joint!r} is not a pose joint")
        if len(self.static_values) != sum(len(j.channels) for j in self.joints):
            raise RigError("rig: static_values must hold one value per channel of the hierarchy")
        if not self.units_per_metre > 0 or not self.fps > 0:
            raise RigError(f"rig: units_per_metre and fps must be > 0, got {self.units_per_metre}, {self.fps}")

    @classmethod
    def from_bvh(cls, bvh: BVH, pose_joints, units_per_metre: float = 100.0, trajectory_joint: str = "Hips") -> Rig:
        """The hierarchy of ``bvh`` with its first frame's channel values as the static ones. The frame rate is
        rounded to 1/1000 fps (files store a rounded frame time: ``0.033333`` s means 30 fps)."""
        return cls(tuple(bvh.joints), tuple(float(v) for v in bvh.motion[0]), float(units_per_metre), round(bvh.fps, 3),
                   tuple(pose_joints), trajectory_joint)

    def empty_bvh(self, frames: int, fps: float) -> BVH:
        """A BVH of this rig with every channel at its static value, ``frames`` frames at ``fps``."""
        motion = np.tile(np.asarray(self.static_values, np.float64), (frames, 1))
        return BVH(list(self.joints), 1.0 / fps, motion)

    def pose_parents(self) -> list[int]:
        """For each pose joint, the index (in ``pose_joints``) of its nearest ancestor among the pose joints, -1
        for none: the bones that a stick figure draws."""
        index = {j.name: i for i, j in enumerate(self.joints)}
        pose = {n: i for i, n in enumerate(self.pose_joints)}
        out = []
        for name in self.pose_joints:
            p = self.joints[index[name]].parent
            while p >= 0 and self.joints[p].name not in pose:
                p = self.joints[p].parent
            out.append(pose[self.joints[p].name] if p >= 0 else -1)
        return out

    def to_dict(self) -> dict:
        return {"joints": [{"name": j.name, "parent": j.parent, "offset": list(j.offset), "channels": list(j.channels),
                            "end_site": j.end_site} for j in self.joints],
                "static_values": list(self.static_values), "units_per_metre": self.units_per_metre, "fps": self.fps,
                "pose_joints": list(self.pose_joints), "trajectory_joint": self.trajectory_joint}

    @classmethod
    def from_dict(cls, d: dict) -> Rig:
        joints = tuple(Joint(j["name"], int(j["parent"]), tuple(float(v) for v in j["offset"]), tuple(j["channels"]),
                             bool(j.get("end_site", False))) for j in d["joints"])
        return cls(joints, tuple(float(v) for v in d["static_values"]), float(d["units_per_metre"]), float(d["fps"]),
                   tuple(d["pose_joints"]), d.get("trajectory_joint", "Hips"))

    def save(self, run_dir) -> Path:
        path = Path(run_dir) / RIG_FILE
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict()))
        tmp.replace(path)
        return path


def capture_rig(bvh_file) -> Rig:
    """The rig of a capture file, its pose joints chosen as the features choose them
    (:meth:`moglow_jax.data.features.Skeleton.from_bvh`); units: centimetres, as the features assume."""
    from .bvh import read_bvh
    from .features import CM_TO_M, Skeleton

    bvh = read_bvh(bvh_file)
    return Rig.from_bvh(bvh, Skeleton.from_bvh(bvh).pose_joints, units_per_metre=1.0 / CM_TO_M)


def load_rig(run_dir) -> Rig:
    """The rig saved with a run; a clear error for runs trained before rigs were saved, or a damaged file."""
    path = Path(run_dir) / RIG_FILE
    if not path.exists():
        raise RigError(f"{path}: no rig saved with this run (runs save rig.json when training starts); "
                       f"retrain, or pass the capture's BVH file with --rig-bvh")
    try:
        return Rig.from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise RigError(f"{path}: not a valid rig file ({e})") from e
