"""Training and evaluation windows of the locomotion clips: :class:`WindowSampler` (random training windows, padded
past a clip's end when asked, with a frame mask) and :func:`all_windows` (every window of a split, for scoring)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .dataset import CONTENTS, STYLES, Clip, Normaliser


@dataclass
class WindowSampler:
    """Random training windows of ``window`` frames, drawn without materialising them.

    Holds the normalised frames of all clips concatenated (memory grows with the frames in the dataset)
    and the valid start indices; batch ``i`` is drawn from ``numpy.random.default_rng([seed, i])``, so
    the data order is a pure function of ``(seed, step)`` and a resumed run sees the same batches.

    By default a window lies inside one clip, so a clip shorter than ``window`` frames is never trained on. With
    ``min_real_frames`` (:meth:`from_clips`) a window may run past its clip's last frame as long as its first
    ``min_real_frames`` frames are the clip's: each clip is followed by ``window - min_real_frames`` copies of its
    last frame, and each batch has ``frame_mask`` ``(batch, window)``, 1 on the clip's frames and 0 on the copies,
    for a loss that leaves them out (the conditioners are causal, so the copies change nothing before them). With
    ``end_frames`` the mask is 0 on that many frames at each end of every clip as well: there the smoothed root,
    whose Gaussian is cut at the clip's ends (``root_ends="truncate"``), lags the body
    (:func:`moglow_jax.data.features.smooth_track`).
    """

    poses: np.ndarray  # (total_frames, D) float32, normalised
    controls: np.ndarray  # (total_frames, C) float32, normalised
    starts: np.ndarray  # valid window starts, into the concatenated arrays
    style: np.ndarray  # per-frame style index
    content: np.ndarray  # per-frame content index
    window: int
    batch_size: int
    seed: int = 0
    shard: tuple[int, int] = (0, 1)  # (index, count): each process takes its slice of every batch
    normaliser: Normaliser | None = None
    frame_mask: np.ndarray | None = None  # (total_frames,) float32: 1 where a frame counts in the loss, else 0
    _index: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self._index = np.arange(self.window)

    @classmethod
    def from_clips(cls, clips: list[Clip], normaliser: Normaliser, window: int, batch_size: int, seed: int = 0,
                   shard=(0, 1), min_real_frames: int | None = None, end_frames: int = 0):
        """``min_real_frames``: None, every window inside one clip; else the fewest of a clip's own frames a window
        may hold (the rest padding, masked: the class docstring), from 1 to ``window``. ``end_frames``: the first
        and last ``end_frames`` frames of every clip are masked too (they still condition the frames after them)."""
        if end_frames < 0:
            raise ValueError(f"end_frames must be >= 0, got {end_frames}")
        need = window if min_real_frames is None else min_real_frames
        if not 1 <= need <= window:
            raise ValueError(f"min_real_frames must be between 1 and the window's {window} frames, got {min_real_frames}")
        usable = [c for c in clips if c.features.num_frames >= need]
        if not usable:
            raise ValueError(f"no clip has the {need} frames a training window needs")
        pad = window - need

        def padded(x):  # the clip, then ``pad`` copies of its last frame
            return np.concatenate([x, np.repeat(x[-1:], pad, axis=0)])

        poses = np.concatenate([padded(normaliser.poses(c.features.pose_vectors())) for c in usable]).astype(np.float32)
        controls = np.concatenate([padded(normaliser.controls(c.features.controls)) for c in usable]).astype(np.float32)
        lengths = np.array([c.features.num_frames for c in usable])
        offsets = np.concatenate([[0], np.cumsum(lengths + pad)[:-1]])
        starts = np.concatenate([o + np.arange(n - need + 1) for o, n in zip(offsets, lengths)])
        style = np.repeat([STYLES.index(c.style) if c.style in STYLES else 0 for c in usable], lengths + pad)
        content = np.repeat([CONTENTS.index(c.content) if c.content in CONTENTS else 0 for c in usable], lengths + pad)
        mask = None
        if min_real_frames is not None or end_frames:
            def clip_mask(n):
                m = np.r_[np.zeros(min(end_frames, n), np.float32), np.ones(max(n - 2 * end_frames, 0), np.float32)]
                return np.r_[m, np.zeros(n + pad - len(m), np.float32)]

            mask = np.concatenate([clip_mask(n) for n in lengths])
        return cls(poses, controls, starts, style, content, window, batch_size, seed, tuple(shard), normaliser, mask)

    @property
    def num_windows(self) -> int:
        return len(self.starts)

    def batch(self, step: int, whole: bool = False) -> dict:
        """Batch ``step`` (this process's shard of it, or the whole batch with ``whole=True``)."""
        rng = np.random.default_rng([self.seed, step % 2**32])  # step -1: the init batch
        chosen = self.starts[rng.integers(0, len(self.starts), self.batch_size)]
        idx = chosen[:, None] + self._index[None, :]
        poses = self.poses[idx]
        if self.normaliser is not None:
            poses = self.normaliser.jitter(poses, rng)
        i, n = (0, 1) if whole else self.shard
        per = self.batch_size // n
        sl = slice(i * per, (i + 1) * per)
        chosen, idx, poses = chosen[sl], idx[sl], poses[sl]
        out = {"poses": poses, "controls": self.controls[idx], "style": self.style[chosen], "content": self.content[chosen]}
        if self.frame_mask is not None:
            out["frame_mask"] = self.frame_mask[idx]
        return out


def all_windows(clips: list[Clip], normaliser: Normaliser, window: int, hop: int | None = None, seed: int = 1234) -> dict:
    """Every window of a split with a hop (default: non-overlapping), for evaluation (constant features
    jittered with a fixed seed, so every model sees the same windows)."""
    hop = hop or window
    poses, controls, styles = [], [], []
    for c in clips:
        p = normaliser.poses(c.features.pose_vectors()).astype(np.float32)
        u = normaliser.controls(c.features.controls).astype(np.float32)
        for s in range(0, c.features.num_frames - window + 1, hop):
            poses.append(p[s : s + window])
            controls.append(u[s : s + window])
            styles.append(STYLES.index(c.style) if c.style in STYLES else 0)
    if not poses:
        raise ValueError(f"no clip has the {window} frames an evaluation window needs")
    jittered = normaliser.jitter(np.stack(poses), np.random.default_rng(seed))
    return {"poses": jittered, "controls": np.stack(controls), "style": np.array(styles)}
