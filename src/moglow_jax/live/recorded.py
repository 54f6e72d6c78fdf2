"""Recorded motion for ``moglow-jax view``: a ``samples.npz`` (from ``sample`` or a live recording) or any BVH file
the reader accepts, as world joint positions in metres, Y up.

* ``samples.npz``: each sample is one motion, the positions as written out (``world_positions_locked`` where
  present, else ``world_positions``), with the file's ``joints``, ``parents`` and ``fps``.
* BVH: every joint but the End Sites (and a top root that is not the hips) by forward kinematics. The units and
  the up axis come from the figure: the axis along which it is tallest (median over frames of its extent) is up,
  and a Z-up file is turned to Y up; its height says metres (0.6-3) or centimetres (60-300). Any other figure is
  refused, naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.bvh import BVHError, forward_kinematics, read_bvh
from ..data.folders import CENTIMETRES_HEIGHT, METRES_HEIGHT, pose_joints_of


class RecordedError(ValueError):
    """A file ``view`` cannot show (the message names it)."""


def _npz_motions(path: Path) -> list[dict]:
    try:
        d = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise RecordedError(f"{path}: not a readable .npz file ({e})") from None
    key = "world_positions_locked" if "world_positions_locked" in d.files else "world_positions"
    missing = [k for k in (key, "joints", "parents", "fps") if k not in d.files]
    if missing:
        raise RecordedError(f"{path}: not a samples.npz written by moglow-jax (missing {missing})")
    world = np.asarray(d[key], np.float64)
    if world.ndim == 3:
        world = world[None]
    joints, parents = [str(j) for j in d["joints"]], [int(p) for p in d["parents"]]
    if world.ndim != 4 or world.shape[2:] != (len(joints), 3):
        raise RecordedError(f"{path}: {key} has shape {world.shape}; expected (samples, frames, {len(joints)}, 3)")
    fps = float(d["fps"])
    return [{"name": f"{path.name} [{i}]", "fps": fps, "joints": joints, "parents": parents, "frames": w}
            for i, w in enumerate(world)]


def _bvh_motion(path: Path) -> dict:
    try:
        bvh = read_bvh(path)
    except (BVHError, OSError) as e:
        raise RecordedError(str(e) if isinstance(e, BVHError) else f"{path}: cannot read ({e})") from None
    if bvh.num_frames == 0:
        raise RecordedError(f"{path}: the file has no frames")
    names = pose_joints_of(bvh)  # End Sites aside, and a top root that is not the hips (the capture's joint_Root)
    keep = [i for i, j in enumerate(bvh.joints) if j.name in names and not j.end_site]
    index = {old: new for new, old in enumerate(keep)}
    parents = [index.get(bvh.joints[i].parent, -1) for i in keep]
    world = forward_kinematics(bvh)[:, keep]
    extent = np.median(world.max(axis=1) - world.min(axis=1), axis=0)
    up = int(np.argmax(extent))
    if up == 2:  # Z up: turn Z into Y (x, y, z) -> (x, z, -y)
        world = np.stack([world[..., 0], world[..., 2], -world[..., 1]], axis=-1)
    elif up != 1:
        raise RecordedError(f"{path}: the figure is tallest along X; view needs Y-up or Z-up files")
    height = float(extent[up])
    if METRES_HEIGHT[0] <= height <= METRES_HEIGHT[1]:
        scale = 1.0
    elif CENTIMETRES_HEIGHT[0] <= height <= CENTIMETRES_HEIGHT[1]:
        scale = 0.01
    else:
        raise RecordedError(f"{path}: the figure is {height:.3g} units tall: neither metres (about 1.2-1.9) nor "
                            f"centimetres (about 120-190)")
    world = world * scale
    world[..., 1] -= np.percentile(world[..., 1].min(axis=1), 5)  # stand on the ground
    return {"name": path.name, "fps": float(bvh.fps), "joints": [bvh.joints[i].name for i in keep], "parents": parents,
            "frames": world}


def load_motions(paths) -> list[dict]:
    """Every motion in ``paths`` (npz samples and BVH files), in order."""
    out = []
    for p in paths:
        p = Path(p)
        if not p.is_file():
            raise RecordedError(f"{p}: no such file")
        name = p.name.lower()
        if name.endswith(".npz"):
            out += _npz_motions(p)
        elif name.endswith((".bvh", ".bvh.gz")):
            out.append(_bvh_motion(p))
        else:
            raise RecordedError(f"{p}: view shows samples.npz files and BVH files (.bvh, .bvh.gz)")
    return out


def motion_json(motion: dict, offset_x: float = 0.0) -> dict:
    """A motion for the page: positions rounded to millimetres, the first frame's hips put at ``x = offset_x``,
    ``z = 0`` (so several files stand side by side)."""
    frames = np.array(motion["frames"], np.float64)
    frames[..., 0] += offset_x - frames[0, 0, 0]
    frames[..., 2] -= frames[0, 0, 2]
    return {"name": motion["name"], "fps": motion["fps"], "joints": motion["joints"], "parents": motion["parents"],
            "frames": np.round(frames, 3).reshape(len(frames), -1).tolist()}
