"""Training data: the clips of a split, augmented and normalised, as a window sampler and validation windows."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np

from ..data import dataset as D
from ..data import sampler as S
from ..data.rig import capture_rig
from ..data.starts import style_starts, walking_start
from ..models import registry
from ..models.bone_carry import BoneCarry
from ..models.foot_carry import FootCarry
from ..runs.config import TrainConfig


def without_styles(files: list, styles: tuple[str, ...]) -> list:
    """The files whose name's style is not one of ``styles`` (files of another naming are kept)."""
    if not styles:
        return files
    return [f for f in files if D.NAME_PATTERN.search(f.name) is None or D.labels(f)["style"] not in styles]


def prepare_data(cfg: TrainConfig, data_dir=None, normaliser: D.Normaliser | None = None):
    """Training sampler (this process's shard), validation windows, the normaliser, the sampling start
    (:func:`walking_start`, autoregressive models; else None) and the configuration, whose model holds its foot
    carry fitted to the training clips when ``foot_carry`` is set and the model has none yet."""
    settings = cfg.features
    train_files = without_styles(D.split_files(data_dir, "train"), cfg.held_out)
    train = D.load_clips(D.spread(train_files, cfg.max_clips), settings)
    val_files = without_styles(D.split_files(data_dir, "val"), cfg.held_out)
    if cfg.max_clips:  # a strided subset of the validation files, about a quarter as many as the training clips
        val_files = val_files[:: max(1, len(val_files) // max(1, cfg.max_clips // 4))]
    val = D.load_clips(val_files, settings)
    spec = registry.spec(cfg.model_type)
    start = walking_start(train, cfg.model.tau) if spec.autoregressive else None
    if start is not None and cfg.condition_on_style:
        start["styles"] = style_starts(train, cfg.model.tau)
    train = D.augment(train, cfg.mirror, cfg.reverse)
    trim = cfg.clip_end_frames if cfg.normaliser_frames == "counted" else 0
    normaliser = normaliser or D.Normaliser.fit(train, drop_constant=cfg.constant_features == "drop", trim_ends=trim)
    if normaliser.feature_dim != cfg.model.pose_dim:
        dropped = f" ({int(normaliser.constant.sum())} constant features dropped)" if normaliser.drop_constant else ""
        raise ValueError(f"the data have {normaliser.feature_dim} pose features per frame{dropped} but the model's "
                         f"pose_dim is {cfg.model.pose_dim}: --set pose_dim={normaliser.feature_dim}")
    parents = capture_rig(train_files[0]).pose_parents() if cfg.bone_carry else None
    cfg = with_carry(cfg, train, normaliser, parents)
    multiple = spec.frame_multiple(cfg.model)
    if cfg.window_frames % multiple:
        raise ValueError(f"window_frames={cfg.window_frames} must be a multiple of {multiple} for {cfg.model_type}")
    window = cfg.window_frames + spec.context_frames(cfg.model)
    shard = (jax.process_index(), jax.process_count())
    min_real = spec.context_frames(cfg.model) + cfg.min_window_frames if cfg.min_window_frames else None
    sampler = S.WindowSampler.from_clips(train, normaliser, window, cfg.batch_size, cfg.seed, shard, min_real,
                                         cfg.clip_end_frames)
    val_windows = S.all_windows(val, normaliser, window)
    n = min(cfg.val_windows, len(val_windows["poses"]))
    val_windows = {k: v[:n] for k, v in val_windows.items()}
    return sampler, val_windows, normaliser, start, cfg


def with_carry(cfg: TrainConfig, train: list, normaliser: D.Normaliser, parents=None) -> TrainConfig:
    """``cfg`` with a foot carry (:class:`FootCarry`) fitted to the training clips when ``foot_carry`` is set and the
    model has none, and a bone carry (:class:`BoneCarry`, on the skeleton's ``parents``) when ``bone_carry`` is; a
    setting that cannot have one is an error naming why."""
    if cfg.bone_carry and getattr(cfg.model, "bone_carry", None) is None:
        if parents is None:
            raise ValueError("bone_carry: the skeleton's parents are needed to fit the bone carry")
        joints = tuple(j.strip() for j in cfg.bone_carry_joints.split(",") if j.strip())
        bone = BoneCarry.fit([c.features for c in train], normaliser, train[0].features.skeleton.pose_joints, parents,
                             cfg.bone_carry_ratio, joints, cfg.bone_carry_order)
        cfg = replace(cfg, model=replace(cfg.model, bone_carry=bone))
    if not cfg.foot_carry or getattr(cfg.model, "carry", None) is not None:
        return cfg
    if cfg.model_type != "moglow":
        raise ValueError(f"foot_carry=true is a MoGlow setting; model_type {cfg.model_type!r} has no carry")
    carry = FootCarry.fit([c.features for c in train], normaliser, train[0].features.skeleton.pose_joints,
                          cfg.foot_carry_swing, cfg.foot_carry_weight, cfg.foot_carry_planted_factor,
                          cfg.foot_carry_contact, cfg.foot_carry_joint)
    return replace(cfg, model=replace(cfg.model, carry=carry))


def model_batch(cfg: TrainConfig, raw: dict) -> dict:
    batch = {"poses": raw["poses"], "controls": raw["controls"]}
    if "frame_mask" in raw:
        batch["frame_mask"] = raw["frame_mask"]
    if cfg.condition_on_style:
        batch["global_cond"] = np.eye(len(D.STYLES), dtype=np.float32)[raw["style"]]
    return batch
