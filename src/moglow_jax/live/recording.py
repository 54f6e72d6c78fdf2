"""A live recording written as ``sample --bvh`` writes its samples: ``samples.npz`` (the same arrays, one sample)
and a BVH file on the run's rig (:func:`moglow_jax.synthesis.bvh_export.export_samples`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..data.features import place_poses
from ..runs.run_dir import RunError
from ..synthesis.bvh_export import export_samples


def write_recording(model, rec: dict, out_dir, name: str = "live") -> dict:
    """``samples.npz`` and ``<name>_0.bvh`` (where the run has a rig) in ``out_dir`` from a
    :meth:`~.character.Character.stop_recording`; returns the files written and the frame count."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    joints, parents = model.joints, model.parents
    extra = {}
    rig = None
    try:
        rig = model.run.rig()
        extra["rig_json"] = json.dumps(rig.to_dict())
    except (RunError, OSError, ValueError):
        rig = None  # a run saved without a rig: the npz only
    if "contacts" in rec:
        extra["contacts"] = rec["contacts"][None]
    raw_world = place_poses(rec["raw"], rec["root"])
    npz = out_dir / "samples.npz"
    tmp = out_dir / "samples.tmp.npz"
    np.savez(tmp, world_positions=place_poses(rec["rigid"], rec["root"])[None], local_poses=rec["rigid"][None],
             world_positions_raw=raw_world[None], local_poses_raw=rec["raw"][None], world_positions_locked=rec["world"][None],
             bone_lengths=model.lengths, root=rec["root"], controls=rec["controls"], fps=rec["fps"],
             joints=np.array(joints), parents=np.array(parents), temperature=rec["temperature"], seed=rec["seed"], **extra)
    tmp.replace(npz)
    files = {"npz": str(npz), "frames": int(len(rec["world"]))}
    if rig is not None:
        exported = export_samples(rec["world"][None], rec["fps"], rig, out_dir, prefix=name)
        files["bvh"] = exported["files"][0]
    return files
