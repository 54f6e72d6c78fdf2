"""What the locomotion scripts share: the training data's range of local joint positions, how far poses leave it,
and printing and saving a result."""

from __future__ import annotations

import json

import numpy as np

from moglow_jax.data import dataset as D


def training_pose_range(cfg, data_dir=None) -> tuple[np.ndarray, np.ndarray]:
    """Per joint coordinate ``(J, 3)``, the [min, max] of the training clips' local poses (metres, root frame)."""
    settings = cfg.features
    real = np.concatenate([c.features.poses for c in D.load_split("train", data_dir, settings)])
    return real.min(0), real.max(0)


def outside(poses: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """How far (m) each coordinate of ``poses (..., J, 3)`` lies outside [lo, hi]; 0 inside."""
    with np.errstate(invalid="ignore"):
        return np.maximum(poses - hi, lo - poses).clip(0)


def report(result: dict, out=None, shown=None) -> None:
    """Print ``shown`` (default: the result) as JSON and write the result to ``out`` if given."""
    print(json.dumps(result if shown is None else shown, indent=2))
    if out:
        with open(out, "w") as f:
            json.dump(result, f, indent=2)
