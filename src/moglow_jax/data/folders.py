"""A folder of BVH files a user brings: chosen by name, checked by content against the model's skeleton.

* Files: ``*.bvh`` and ``*.bvh.gz`` only (any case); hidden files and temporaries (``*.tmp``, the writer's own)
  never; a clip present as both ``walk.bvh`` and ``walk.bvh.gz`` is read once (the uncompressed one).
* Skeleton: each file's joints (End Sites aside) must contain the model's pose joints with the same parents
  among them; a top root joint that is not the hips (``joint_Root`` in the shared data) is left out by name,
  whether it moves or not. Missing or extra joints and different parents are reported by file.
* Units and up axis, from the motion: how far the head stands above the toes (median over frames, by forward
  kinematics). About 1.2-1.7 units means metres, 120-170 centimetres; metres are converted to the centimetres
  the features expect. A figure whose head is not above its toes along +Y (Z-up files) is refused.

``on_mismatch="stop"`` raises :class:`FolderError` at the first file that does not fit; ``"skip"`` leaves it out
with a warning and goes on.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bvh import BVH, BVHError, forward_kinematics, read_bvh

#: Toe-to-head heights that read as metres or centimetres.
METRES_HEIGHT = (0.6, 3.0)
CENTIMETRES_HEIGHT = (60.0, 300.0)


class FolderError(ValueError):
    """A file of a folder that does not fit the model (the message names the file and what is wrong)."""


@dataclass(frozen=True)
class ExpectedSkeleton:
    """The model's pose: joint names in pose order and each one's parent index among them (-1: none)."""

    joints: tuple[str, ...]
    parents: tuple[int, ...]
    hips: str = "Hips"
    head: str = "Head"
    toes: str = "Toes_L"


def bvh_files(folder) -> list[Path]:
    """The folder's BVH files by name: ``*.bvh`` and ``*.bvh.gz``, no temporaries, each clip once, sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: not a folder")
    by_stem: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        name = p.name.lower()
        if p.name.startswith(".") or not p.is_file():
            continue
        if name.endswith(".bvh"):
            by_stem[p.name[:-4]] = p  # the uncompressed file wins over a .gz of the same clip
        elif name.endswith(".bvh.gz"):
            by_stem.setdefault(p.name[:-7], p)
    files = sorted(by_stem.values())
    if not files:
        raise FileNotFoundError(f"no .bvh or .bvh.gz files in {folder}")
    return files


def units_per_metre(bvh: BVH, expected: ExpectedSkeleton) -> float:
    """100 for centimetres, 1 for metres, from how tall the figure stands (head above toes, median over frames
    by forward kinematics); FolderError when it is neither, or when the head is not above the toes along +Y."""
    names = bvh.names
    if expected.head not in names or expected.toes not in names:
        raise FolderError(f"{bvh.source}: cannot measure the figure (no {expected.head!r} or {expected.toes!r})")
    frames = np.linspace(0, bvh.num_frames - 1, min(bvh.num_frames, 30)).astype(int)
    sub = BVH(bvh.joints, bvh.frame_time, bvh.motion[frames], bvh.source)
    world = forward_kinematics(sub)
    up = np.median(world[:, names.index(expected.head)] - world[:, names.index(expected.toes)], axis=0)
    axis = int(np.argmax(np.abs(up)))
    if axis != 1 or up[1] <= 0:
        raise FolderError(f"{bvh.source}: the head is along {'+' if up[axis] > 0 else '-'}{'XYZ'[axis]} from the "
                          f"toes; the model needs Y-up files (convert the file's axes first)")
    height = float(np.linalg.norm(up))
    if METRES_HEIGHT[0] <= height <= METRES_HEIGHT[1]:
        return 1.0
    if CENTIMETRES_HEIGHT[0] <= height <= CENTIMETRES_HEIGHT[1]:
        return 100.0
    raise FolderError(f"{bvh.source}: the figure stands {height:.3g} units from toes to head: neither metres (about "
                      f"1.2-1.7) nor centimetres (about 120-170); rescale the file")


def pose_joints_of(bvh: BVH, hips: str = "Hips") -> list[str]:
    """The file's joints (End Sites aside), without a top root that is not the hips (by name)."""
    names = [j.name for j in bvh.joints if not j.end_site]
    if names and names[0] != hips and hips in names:
        names = names[1:]
    return names


def skeleton_problems(bvh: BVH, expected: ExpectedSkeleton) -> list[str]:
    """What keeps ``bvh`` from the model's skeleton: missing joints, extra joints, different parents."""
    have = pose_joints_of(bvh, expected.hips)
    missing = [n for n in expected.joints if n not in have]
    extra = [n for n in have if n not in expected.joints]
    problems = []
    if missing:
        problems.append(f"missing joints {missing}")
    if extra:
        problems.append(f"extra joints {extra}")
    if not missing:
        index = {j.name: i for i, j in enumerate(bvh.joints)}
        for name, parent in zip(expected.joints, expected.parents):
            p = bvh.joints[index[name]].parent
            while p >= 0 and bvh.joints[p].name not in expected.joints:
                p = bvh.joints[p].parent
            got = bvh.joints[p].name if p >= 0 else None
            want = expected.joints[parent] if parent >= 0 else None
            if got != want:
                problems.append(f"{name!r} hangs from {got!r}, the model's from {want!r}")
    return problems


def to_centimetres(bvh: BVH, units: float) -> BVH:
    """``bvh`` with offsets and position channels scaled from ``units`` per metre to centimetres."""
    if units == 100.0:
        return bvh
    scale = 100.0 / units
    motion = bvh.motion.copy()
    joints = []
    for j, col in zip(bvh.joints, bvh.channel_offsets()):
        joints.append(type(j)(j.name, j.parent, tuple(v * scale for v in j.offset), j.channels, j.end_site))
        for k, ch in enumerate(j.channels):
            if ch.endswith("position"):
                motion[:, col + k] *= scale
    return BVH(joints, bvh.frame_time, motion, bvh.source)


def read_folder(folder, expected: ExpectedSkeleton, on_mismatch: str = "stop") -> list[tuple[Path, BVH]]:
    """Every BVH file of ``folder`` that fits the model, in centimetres; see the module doc for the checks."""
    if on_mismatch not in ("stop", "skip"):
        raise ValueError(f"on_mismatch must be 'stop' or 'skip', got {on_mismatch!r}")
    out = []
    for path in bvh_files(folder):
        try:
            bvh = read_bvh(path)
            problems = skeleton_problems(bvh, expected)
            if problems:
                raise FolderError(f"{path}: does not fit the model's skeleton: {'; '.join(problems)}")
            bvh = to_centimetres(bvh, units_per_metre(bvh, expected))
        except (BVHError, FolderError) as e:
            if on_mismatch == "stop":
                raise FolderError(f"{e} (pass --on-mismatch skip to leave such files out)") from None
            warnings.warn(f"skipped: {e}", stacklevel=2)
            continue
        out.append((path, bvh))
    if not out:
        raise FolderError(f"{folder}: no file fits the model's skeleton")
    return out
