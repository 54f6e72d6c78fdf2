"""Where sampling starts: a few frames of real walking chosen from training clips, per style too."""

from __future__ import annotations

import numpy as np

from . import dataset as D


def walking_start(clips: list, frames: int, style: str = "normal") -> dict:
    """Where sampling starts: ``frames`` consecutive frames of real walking from the training clips (unaugmented).

    The longest ``walk`` clip, preferring the given ``style`` (any clip when none is labelled ``walk``), taken from
    its middle, where the gait is steady. Returns ``{"clip", "first_frame", "pose_vectors" (frames, D)}`` in the
    data's units (metres, contacts in {0, 1}), the pose vectors the model is trained on before normalisation.
    """
    pool = [c for c in clips if c.augmentation == "none" and c.features.num_frames >= frames]
    if not pool:
        raise ValueError(f"no training clip has the {frames} frames a sampling start needs")
    walks = [c for c in pool if c.content == "walk"] or pool
    clip = max(walks, key=lambda c: (c.style == style, c.features.num_frames, c.name))
    first = (clip.features.num_frames - frames) // 2
    return {"clip": clip.name, "first_frame": int(first),
            "pose_vectors": clip.features.pose_vectors()[first : first + frames].astype(np.float64)}


def style_starts(clips: list, frames: int) -> dict[str, dict]:
    """Per capture style with a ``walk`` clip among ``clips``: :func:`walking_start` of that style's clips (where a
    style-conditioned run's samples of that style start)."""
    out = {}
    for style in D.STYLES:
        walks = [c for c in clips if c.style == style and c.content == "walk" and c.augmentation == "none"
                 and c.features.num_frames >= frames]
        if walks:
            out[style] = walking_start(walks, frames, style)
    return out
