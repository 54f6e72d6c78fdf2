"""What the locomotion scripts share: the training data's range of local joint positions, how far poses leave it,
and printing and saving a result."""

from __future__ import annotations

import json

import numpy as np

from moglow_jax.evaluation.paths import outside, pose_range

__all__ = ["outside", "report", "training_pose_range"]


def training_pose_range(cfg, data_dir=None) -> tuple[np.ndarray, np.ndarray]:
    """Per joint coordinate ``(J, 3)``, the [min, max] of the training clips' local poses (metres, root frame)."""
    return pose_range(cfg, data_dir)


def report(result: dict, out=None, shown=None) -> None:
    """Print ``shown`` (default: the result) as JSON and write the result to ``out`` if given."""
    print(json.dumps(result if shown is None else shown, indent=2))
    if out:
        with open(out, "w") as f:
            json.dump(result, f, indent=2)
