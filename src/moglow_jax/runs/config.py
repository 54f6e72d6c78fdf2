"""Run configuration: a model preset plus training settings, overridable with ``key=value`` strings.

Two kinds of "steps" never share a name: ``steps`` is the number of **training** steps (optimiser updates);
``flow_steps`` is the model's number of **flow** steps per level (``K``). ``--set num_steps=...`` is refused with
a message naming both.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields, replace
from typing import Any

from ..models import moglow, registry
from ..models.bone_carry import check_order as check_bone_carry_order
from ..models.foot_carry import check_settings as check_carry_settings

#: Model settings renamed since older runs were saved: old name -> new name (``config.json`` still loads).
RENAMED_MODEL_KEYS = {"num_steps": "flow_steps"}
#: Model settings removed since older runs were saved (``config.json`` still loads): every value they could take
#: computed the same function as the one left (``schedule``: the wavefront training schedule, which measured 2x
#: slower than the sequential one, ``benchmarks/results/variants_small.json``; ``remat``: its memory option).
REMOVED_MODEL_KEYS = frozenset({"schedule", "remat"})
#: Feature settings renamed (old name -> new name): the old ones were twice the Gaussian's standard deviation.
RENAMED_FEATURE_KEYS = {"heading_smoothing_s": "heading_sigma_s", "root_smoothing_s": "root_sigma_s"}
#: The pose features of the Bandai skeleton: 21 joints x 3 coordinates, and 4 foot contacts.
JOINT_FEATURES, CONTACT_FEATURES = 63, 4


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (the model's own settings are in ``model``; see :class:`MoGlowConfig`)."""

    model_type: str = "moglow"  # moglow, fixed (fixed-length Glow), lstm_mse, lstm_gauss (baselines)
    preset: str = "small"
    steps: int = 4000  # training steps (optimiser updates); the model's flow steps are model.flow_steps
    batch_size: int = 32
    window_frames: int = 70  # predicted frames per training window (tau more frames precede them)
    #: 0: every training window lies inside one clip, so clips shorter than ``tau + window_frames`` frames are left
    #: out (at 10 + 70 frames, 218 of the capture's 255 training runs, every run of five of its seven styles). N > 0: a
    #: window may run past its clip's end as long as N of its predicted frames are the clip's; the rest is padding,
    #: left out of the loss (data.sampler.WindowSampler; MoGlow only). Measured in experiments/locomotion/HISTORY.md.
    min_window_frames: int = 0
    #: Frames at each end of every training clip left out of the loss (they still condition the frames after them;
    #: MoGlow only): with ``root_ends="truncate"`` the smoothed root's Gaussian is cut at a clip's ends, so there the
    #: root lags the body (at a run's last frame by about 0.37 m, its speed 1.1 m/s against 2.8). 12 frames is the
    #: Gaussian's 3 sigma at 20 fps.
    clip_end_frames: int = 0
    #: The frames the normaliser is fitted on: "all" (every frame of the training clips) or "counted" (without the
    #: ``clip_end_frames`` at each end, the frames the loss counts). Measured in experiments/locomotion/HISTORY.md.
    normaliser_frames: str = "all"
    peak_lr: float = 1e-3
    warmup: int = 1000
    floor_lr: float = 1e-4
    clip_value: float = 5.0
    clip_norm: float = 100.0
    seed: int = 0
    fps: float = 20.0
    #: MoGlow's control: the root's heading and ground track smoothed with Gaussians of these standard deviations
    #: (seconds); 0 keeps the raw heading or the hips' own projection, whose sway makes the per-frame control
    #: oscillate with the gait (data.features.root_trajectory).
    heading_sigma_s: float = 0.2
    root_sigma_s: float = 0.2
    #: How those Gaussians treat a clip's ends (data.features.smooth_track): "reflect" extends the tracks by point
    #: reflection first, as the synthetic paths are, so the root neither lags nor slows there; "truncate" (runs saved
    #: before, and the default: the gait along drawn paths is better with it) renormalises the kernel over the frames
    #: there are. Measured in experiments/locomotion/HISTORY.md.
    root_ends: str = "truncate"
    #: The heel and toe contacts of both feet as four more pose features (data.features.foot_contacts).
    foot_contacts: bool = True
    #: MoGlow only: each foot joint in contact is drawn toward where it stood in the world in the previous frame
    #: (models.foot_carry); the model's ``carry`` is fitted to the training data and saved with the run. On in the
    #: ``cpu`` and ``demo`` presets (experiments/locomotion/HISTORY.md); runs saved before it load without it.
    foot_carry: bool = False
    #: The carry's swinging spread (models.foot_carry.FootCarry.fit): "step" (frame-to-frame motion; the ``demo``
    #: preset) or "acceleration" (departure from constant velocity; the ``cpu`` preset), each chosen on validation.
    foot_carry_swing: str = "step"
    #: Whose contact weights the carry (models.foot_carry.WEIGHTS): "previous" (the previous frame's, a function of
    #: the conditioning alone), "current" (the frame's own sampled contact: the frame a foot lifts swings freely) or
    #: "either" (the larger: the frame a foot lands is held too; the ``demo`` and ``cpu`` presets) or "both" (the
    #: smaller: only a joint in contact in both frames is held; its landing and lift swing freely), each measured on
    #: validation in experiments/locomotion/HISTORY.md.
    foot_carry_weight: str = "previous"
    #: The carry's planted spread is this factor times the one measured on the training data (models.foot_carry):
    #: below 1 a planted joint is drawn harder toward where it stood (the likelihood stays exact for any positive
    #: factor; only what the flow finds easy to express changes). Measured in experiments/locomotion/HISTORY.md.
    foot_carry_planted_factor: float = 1.0
    #: How the carry reads a contact as its weight (models.foot_carry.CONTACT_READS): the number clipped to [0, 1]
    #: ("clipped"; runs saved before the setting) or set above the contact level 0.5 ("level": a sampled contact
    #: between 0 and 1 holds the joint or lets it swing, never half pulls it; the ``demo`` and ``cpu`` presets).
    #: Measured in experiments/locomotion/HISTORY.md.
    foot_carry_contact: str = "clipped"
    #: Whose contact weights each carried joint (models.foot_carry.JOINT_READS): its own ("own"; runs saved before the
    #: setting) or its foot's, the larger of its heel's and toe's ("foot": the foot drawn as one piece).
    foot_carry_joint: str = "own"
    #: MoGlow only: the elbows', hands' and knees' distances from their parents drawn toward the bones' lengths by
    #: a fixed radial map after the flow (models.bone_carry; its lengths fitted to the training data and saved with
    #: the run), scaling each joint's log-distance from its bone's length by ``bone_carry_ratio``.
    bone_carry: bool = False
    bone_carry_ratio: float = 0.1
    #: The joints the bone carry holds, comma-separated (models.bone_carry.DEFAULT_JOINTS: elbows, hands, knees).
    bone_carry_joints: str = "LowerArm_L,Hand_L,LowerArm_R,Hand_R,LowerLeg_L,LowerLeg_R"
    #: Where the bone carry sits in the generative direction: "before_foot_carry" (flow, bone carry, foot carry) or
    #: "after_foot_carry" (flow, foot carry, bone carry: a planted heel or toe is drawn to where it stood, then onto
    #: its bone). models.bone_carry.ORDERS.
    bone_carry_order: str = "before_foot_carry"
    mirror: bool = True
    reverse: bool = True
    condition_on_style: bool = False
    #: Styles left out of training and validation, comma-separated (``elderly`` or ``elderly,youthful``): for
    #: measuring how a model scores capture of a style it has never seen. Empty: every style.
    held_out_styles: str = ""
    #: Pose features that never vary in the training data (the hips' local x and z): ``jitter`` keeps them in
    #: the model, normalised to 1 mm and jittered; ``drop`` models only the others (set the model's
    #: ``pose_dim`` to their number: 61 for the Bandai skeleton) and restores the constants in every sample.
    constant_features: str = "jitter"
    max_clips: int = 0  # 0: all clips of the split (a smaller number for quick runs and tests)
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    val_every: int = 500
    val_windows: int = 256
    log_every: int = 10
    model: Any = field(default_factory=lambda: moglow.preset("small"))

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "model"}
        d["model"] = dataclasses.asdict(self.model)
        return d

    @property
    def held_out(self) -> tuple[str, ...]:
        """:attr:`held_out_styles` as a tuple, each a style of the capture (``data.dataset.STYLES``)."""
        from ..data.dataset import STYLES

        names = tuple(n.strip() for n in self.held_out_styles.split(",") if n.strip())
        unknown = [n for n in names if n not in STYLES]
        if unknown:
            raise ValueError(f"held_out_styles: unknown style {unknown[0]!r}; the styles are {', '.join(STYLES)}")
        if len(set(names)) >= len(STYLES):
            raise ValueError("held_out_styles: at least one style must be left for training")
        return names

    @property
    def features(self):
        """The :class:`~moglow_jax.data.features.FeatureSettings` this run's data are made with."""
        from ..data.features import FeatureSettings

        return FeatureSettings(self.fps, self.heading_sigma_s, self.root_sigma_s, self.foot_contacts, self.root_ends)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        # Runs saved before the smoothing was named by its standard deviation and the contacts were added: the
        # old settings were twice the standard deviation, and those runs have no contacts.
        for old, new in RENAMED_FEATURE_KEYS.items():
            if old in d:
                d.setdefault(new, d.pop(old) / 2)
        if "heading_sigma_s" in d and "root_sigma_s" not in d:
            d["root_sigma_s"] = 0.0
        d.setdefault("foot_contacts", False)
        d.setdefault("root_ends", "truncate")
        model_cls = registry.config_class(d.get("model_type", "moglow"))
        model = {RENAMED_MODEL_KEYS.get(k, k): v for k, v in d.get("model", {}).items() if k not in REMOVED_MODEL_KEYS}
        # Settings added since a run was saved take the value the run was trained with, not today's default.
        d["model"] = model_cls(**{**getattr(model_cls, "LEGACY", {}), **model})
        return cls(**d)

    def save(self, path) -> None:
        """Write ``config.json`` atomically (a temporary file, then a rename)."""
        from pathlib import Path

        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2))
        tmp.replace(path)


TRAIN_PRESETS = {
    # The paper's recipe (for a GPU): batch 100, 80k steps, Noam peak 1e-3 after 1000 warm-up steps.
    "paper": dict(steps=80_000, batch_size=100, window_frames=70, peak_lr=1e-3, warmup=1000, floor_lr=1e-4,
                  checkpoint_every=2000, val_every=2000),
    # The LSTM recipe at CPU sizes (4,500 steps); wall times are in experiments/locomotion/HISTORY.md.
    "small": dict(steps=4500, batch_size=32, window_frames=70, peak_lr=1e-3, warmup=500, floor_lr=1e-4),
    # The best recipe found for a 2-core CPU (MoGlow: the temporal convolution at the `small` sizes without data
    # dropout, the foot carry, every clip trained on with its ends out of the loss): 1,500 steps, the checkpoint
    # chosen on the validation paths (wall times and the choice in experiments/locomotion/HISTORY.md).
    "cpu": dict(steps=1500, batch_size=32, window_frames=70, peak_lr=1e-3, warmup=500, floor_lr=1e-4, foot_carry=True,
                foot_carry_swing="acceleration", foot_carry_weight="either", foot_carry_contact="level",
                min_window_frames=30, clip_end_frames=12),
    # The main job's preset: a few minutes on a 2-core CPU.
    "demo": dict(steps=1500, batch_size=32, window_frames=70, peak_lr=2e-3, warmup=200, floor_lr=1e-4,
                 checkpoint_every=500, val_every=500, val_windows=128, foot_carry=True, foot_carry_weight="either",
                 foot_carry_contact="level"),
    # Seconds: the tests.
    "tiny": dict(steps=300, batch_size=16, window_frames=30, peak_lr=2e-3, warmup=50, floor_lr=1e-4,
                 checkpoint_every=100, val_every=100, val_windows=64, max_clips=120),
}


def _coerce(value: str, current):
    if isinstance(current, bool):
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected a boolean (true/false), got {value!r}")
    if isinstance(current, int):
        return int(value)
    if isinstance(current, float):
        return float(value)
    if current is None:  # an optional number (base_df): "none" keeps it unset
        if value.lower() in ("none", "null"):
            return None
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _coerce_setting(name: str, value: str, current):
    try:
        return _coerce(value, current)
    except ValueError as e:
        kind = type(current).__name__
        raise ValueError(f"--set {name}={value}: expected {kind} like the default {current!r} ({e})") from None


#: What ``--resume`` may change: how long the run trains and how often it reports, not what a step computes (the
#: learning-rate schedule does not depend on ``steps``, so a run extended on resume equals one started longer).
#: ``keep_checkpoints`` is not among them: a smaller value would delete checkpoints the run has kept.
RESUMABLE_KEYS = ("steps", "checkpoint_every", "val_every", "log_every")


def resume_config(saved: TrainConfig, overrides: list[str] = ()) -> TrainConfig:
    """A saved run's configuration with ``key=value`` changes to :data:`RESUMABLE_KEYS` (``steps=15000`` trains a
    finished run on). Any other setting may be repeated with its saved value (so the command that started a run
    resumes it) but not changed, since the run's checkpoints were made by its saved settings."""
    train_keys = {f.name for f in fields(TrainConfig)} - {"model"}
    for item in overrides:
        k, sep, v = item.partition("=")
        k, v = k.strip(), v.strip()
        if not sep:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key = k.removeprefix("model.")
        owner = saved if key == k and key in train_keys else saved.model
        if not hasattr(owner, key) or key == "carry":
            raise ValueError(f"unknown setting {k!r} for this run")
        value = _coerce_setting(k, v, getattr(owner, key))
        if owner is saved and key in RESUMABLE_KEYS:
            if value < 1:
                raise ValueError(f"--set {k}={v}: must be >= 1")
            saved = replace(saved, **{key: value})
        elif value != getattr(owner, key):
            raise ValueError(f"--set {k}={v}: a resumed run keeps the settings it was trained with ({key}="
                             f"{getattr(owner, key)!r}); only {', '.join(RESUMABLE_KEYS)} can change on --resume")
    return saved


def build_config(preset: str = "small", overrides: list[str] = (), model_type: str | None = None) -> TrainConfig:
    """``preset`` names both the model and training presets; ``overrides`` are ``key=value`` strings for
    a training field (``steps=100``) or a model field (``hidden=64`` or ``model.hidden=64``)."""
    if preset not in TRAIN_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(TRAIN_PRESETS)}")
    pairs = []
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        pairs.append((k.strip(), v.strip()))
    kind = model_type or dict(pairs).get("model_type", "moglow")
    cfg = TrainConfig(model_type=kind, preset=preset, model=registry.preset(kind, preset), **TRAIN_PRESETS[preset])
    train_keys = {f.name for f in fields(TrainConfig)} - {"model", "model_type", "preset"}
    model_keys = {f.name for f in fields(cfg.model)}
    model_changes = {}  # applied together: settings that depend on each other (base, base_df) are checked as a whole
    for k, v in pairs:
        if k == "model_type":
            continue
        key = k[len("model."):] if k.startswith("model.") else k
        if key in RENAMED_FEATURE_KEYS:
            raise ValueError(f"unknown setting {k!r}: use {RENAMED_FEATURE_KEYS[key]}=S, the Gaussian's standard "
                             f"deviation in seconds (half the old {key})")
        if key in RENAMED_MODEL_KEYS:
            raise ValueError(f"unknown setting {k!r}: use steps=N for training steps (optimiser updates) or "
                             f"{RENAMED_MODEL_KEYS[key]}=K for the model's flow steps")
        if not k.startswith("model.") and key in train_keys:
            cfg = replace(cfg, **{key: _coerce_setting(k, v, getattr(cfg, key))})
        elif key in model_keys:
            model_changes[key] = _coerce_setting(k, v, getattr(cfg.model, key))
        else:
            raise ValueError(
                f"unknown setting {k!r}. Training settings: {', '.join(sorted(train_keys))}. "
                f"Model settings ({kind}): {', '.join(sorted(model_keys))}"
            )
    if model_changes:
        cfg = replace(cfg, model=replace(cfg.model, **model_changes))
    if (kind != "moglow" or not cfg.foot_contacts) and "foot_carry" not in dict(pairs):
        cfg = replace(cfg, foot_carry=False)  # the presets' carry is MoGlow's, and it reads the contacts
    for key, default in (("foot_carry_swing", "step"), ("foot_carry_weight", "previous"),
                         ("foot_carry_planted_factor", 1.0), ("foot_carry_contact", "clipped"),
                         ("foot_carry_joint", "own")):
        if not cfg.foot_carry and key not in dict(pairs):
            cfg = replace(cfg, **{key: default})  # no effect without a carry: the value runs saved before it load with
    if "pose_dim" not in {k.removeprefix("model.") for k, _ in pairs} and hasattr(cfg.model, "pose_dim"):
        # The presets' pose_dim follows the features: the joints, and the contacts when they are modelled.
        cfg = replace(cfg, model=replace(cfg.model, pose_dim=JOINT_FEATURES + CONTACT_FEATURES * cfg.foot_contacts))
    if cfg.condition_on_style and getattr(cfg.model, "global_dim", 0) == 0 and hasattr(cfg.model, "global_dim"):
        from ..data.dataset import STYLES

        cfg = replace(cfg, model=replace(cfg.model, global_dim=len(STYLES)))
    check_carry_settings(cfg.foot_carry_swing, cfg.foot_carry_weight, cfg.foot_carry_planted_factor,
                        cfg.foot_carry_contact, cfg.foot_carry_joint)
    if not 0 < cfg.bone_carry_ratio <= 1:
        raise ValueError(f"bone_carry_ratio must be in (0, 1], got {cfg.bone_carry_ratio}")
    check_bone_carry_order(cfg.bone_carry_order)
    if cfg.bone_carry and kind != "moglow":
        raise ValueError(f"bone_carry=true is a MoGlow setting; model_type {kind!r} has no carry")
    if not registry.spec(cfg.model_type).masks_frames:  # the presets' padded windows are MoGlow's
        for key in ("min_window_frames", "clip_end_frames"):
            if key not in dict(pairs):
                cfg = replace(cfg, **{key: 0})
    if not 0 <= cfg.min_window_frames <= cfg.window_frames:
        raise ValueError(f"min_window_frames must be between 0 (whole windows) and window_frames={cfg.window_frames}, "
                         f"got {cfg.min_window_frames}")
    if cfg.min_window_frames and not registry.spec(cfg.model_type).masks_frames:
        raise ValueError(f"min_window_frames={cfg.min_window_frames} pads windows past a clip's end, which "
                         f"{cfg.model_type!r} cannot leave out of its loss; use min_window_frames=0")
    if cfg.clip_end_frames < 0:
        raise ValueError(f"clip_end_frames must be >= 0, got {cfg.clip_end_frames}")
    if cfg.clip_end_frames and not registry.spec(cfg.model_type).masks_frames:
        raise ValueError(f"clip_end_frames={cfg.clip_end_frames}: {cfg.model_type!r} cannot leave frames out of its "
                         f"loss; use clip_end_frames=0")
    if cfg.normaliser_frames not in ("all", "counted"):
        raise ValueError(f"normaliser_frames must be 'all' or 'counted', got {cfg.normaliser_frames!r}")
    if cfg.constant_features not in ("jitter", "drop"):
        raise ValueError(f"constant_features must be 'jitter' or 'drop', got {cfg.constant_features!r}")
    cfg.held_out  # noqa: B018  (names an unknown style)
    cfg.features  # noqa: B018  (names an unknown root_ends)
    return cfg
