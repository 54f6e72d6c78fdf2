"""Generated motion out as BVH files on the capture's rig (joint names, hierarchy, channel order and units).

World joint positions (metres, Y up, the rig's pose joints) at the model's frame rate are resampled to the
output rate (the capture's by default; linear interpolation of positions), fitted with
:func:`moglow_jax.synthesis.inverse_kinematics.fit`, and written one file per sample. Each file is read back
by the project's reader, and the fit's position error is reported with the bone-length mismatch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.bvh import read_bvh, write_bvh
from ..data.features import resample
from ..data.rig import Rig
from . import inverse_kinematics as ik


def export_samples(world: np.ndarray, fps: float, rig: Rig, out_dir, out_fps: float | None = None,
                   settings: ik.FitSettings | None = None, prefix: str = "sample") -> dict:
    """Write ``<prefix>_<i>.bvh`` for each sample of ``world`` ``(samples, frames, joints, 3)`` (metres at
    ``fps``); returns the files, the output rate and, per sample, the fit's position error (metres, against
    the resampled positions) and the bone-length report."""
    world = np.asarray(world, np.float64)
    if world.ndim == 3:
        world = world[None]
    if world.ndim != 4:
        raise ValueError(f"export: positions must have shape (samples, frames, joints, 3), got {world.shape}")
    if not fps > 0:
        raise ValueError(f"export: fps must be > 0, got {fps}")
    out_fps = float(out_fps or rig.fps)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files, fits = [], []
    for i, sample in enumerate(world):
        ik.check_positions(rig, sample)
        target = resample(sample, fps, out_fps) if out_fps != fps else sample
        bvh = ik.fit(rig, target, settings or ik.FitSettings(), out_fps)
        path = out_dir / f"{prefix}_{i}.bvh"
        write_bvh(bvh, path, precision=9)
        err = np.linalg.norm(ik.pose_positions(rig, read_bvh(path)) - target, axis=-1)
        bones = ik.bone_length_report(rig, target)
        files.append(str(path))
        fits.append({"file": str(path), "frames": int(len(target)), "mean_error_m": float(err.mean()),
                     "max_error_m": float(err.max()),
                     "bone_length_mean_abs_diff_m": float(np.mean([b["mean_abs_diff_m"] for b in bones.values()])),
                     "bone_length_max_abs_diff_m": float(max(b["max_abs_diff_m"] for b in bones.values())),
                     "bones": bones})
    return {"files": files, "fps": out_fps, "fits": fits}
