"""The foot carry: its prediction keeps planted feet still in the world, it is saved with a run, and a run trained
with it resumes and samples."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax import cli
from moglow_jax.data import dataset as D
from moglow_jax.data import features as F
from moglow_jax.models import moglow as mg
from moglow_jax.models.foot_carry import CARRIED_JOINTS, FootCarry
from moglow_jax.runs import Run, build_config
from moglow_jax.runs.config import TrainConfig
from moglow_jax.training import trainer

CLIPS = ["dataset-2_walk_normal_001", "dataset-2_walk-turn-left_normal_003", "dataset-2_walk_elderly_002"]


@pytest.fixture(scope="module")
def real(data_dir, feature_cache):
    os.environ["MOGLOW_CACHE"] = str(feature_cache)
    clips = D.load_clips([data_dir / "ds2" / f"{name}.bvh.gz" for name in CLIPS])
    normaliser = D.Normaliser.fit(clips)
    carry = FootCarry.fit([c.features for c in clips], normaliser, clips[0].features.skeleton.pose_joints)
    cfg = mg.preset("demo", pose_dim=normaliser.feature_dim, carry=carry)
    yield clips, normaliser, cfg
    os.environ.pop("MOGLOW_CACHE", None)


def _carried(cfg, normaliser, clip):
    """The carry's ``q`` in metres (recovered from ``mu = (1 - r) q``; 0 outside the carried features) and
    ``log r``, for every predicted frame of the clip."""
    x = normaliser.poses(clip.features.pose_vectors())[None]
    u = normaliser.controls(clip.features.controls)[None]
    cond = mg.conditioning(cfg, jnp.asarray(x, jnp.float64), jnp.asarray(u, jnp.float64), jnp.zeros((1, 0)))
    pose = jnp.asarray(x[:, cfg.tau :], jnp.float64)
    mu, log_r = (np.asarray(a, np.float64)[0] for a in cfg.carry.affine(cond, cfg.pose_dim, cfg.tau, cfg.control_dim, pose))
    shrink = -np.expm1(log_r)
    q = np.divide(mu, shrink, out=np.zeros_like(mu), where=np.abs(shrink) > 1e-6)
    return q * normaliser.pose_std + normaliser.pose_mean, log_r


@pytest.mark.parametrize(("weight", "joint"), [("previous", "own"), ("current", "own"), ("either", "own"),
                                               ("both", "own"), ("either", "foot"), ("previous", "foot")])
def test_a_planted_joint_is_drawn_to_its_previous_world_position(real, weight, joint, x64):
    """Independent of the carry's own algebra: for each joint in contact (in the previous frame, in the frame itself
    with ``weight="current"``, in either with ``"either"``, in both with ``"both"``; with ``joint="foot"`` where
    its heel or its toe is) the point the carry draws it
    to, placed on the current root (features.place_poses), is that joint's previous world position, by the factor r
    saved with the model; joints not in contact and every other feature pass unchanged (mu 0, r 1)."""
    clips, normaliser, cfg = real
    cfg = replace(cfg, carry=replace(cfg.carry, weight=weight, joint=joint))
    tau, joints = cfg.tau, clips[0].features.skeleton.pose_joints
    ratio = np.log(np.asarray(cfg.carry.planted_scale) / np.asarray(cfg.carry.swing_scale))
    for clip in clips:
        f = clip.features
        q, log_r = _carried(cfg, normaliser, clip)
        predicted = q[:, : 3 * len(joints)].reshape(-1, len(joints), 3)
        world_before = F.place_poses(f.poses[tau - 1 : -1], f.root[tau - 1 : -1])
        world_predicted = F.place_poses(predicted, f.root[tau:])
        for j, name in enumerate(CARRIED_JOINTS):
            k = joints.index(name)
            foot = [i for i, n in enumerate(CARRIED_JOINTS) if n[-1] == name[-1]] if joint == "foot" else [j]
            before = (f.contacts[tau - 1 : -1, foot] > 0.5).any(-1)
            now = (f.contacts[tau:, foot] > 0.5).any(-1)
            planted = {"previous": before, "current": now, "either": before | now, "both": before & now}[weight]
            assert planted.sum() > 10 and (~planted).sum() > 10
            np.testing.assert_allclose(world_predicted[planted, k], world_before[planted, k], atol=1e-9)
            got = log_r[planted][:, 3 * k : 3 * k + 3]
            np.testing.assert_allclose(got, np.broadcast_to(ratio[j], got.shape), rtol=1e-9)
            np.testing.assert_allclose(log_r[~planted][:, 3 * k : 3 * k + 3], 0.0, atol=1e-12)
        others = np.ones(cfg.pose_dim, bool)
        others[np.ravel(cfg.carry.index)] = False
        np.testing.assert_allclose(log_r[:, others], 0.0, atol=1e-12)


@pytest.mark.parametrize("contact", ["clipped", "level"])
def test_a_contact_between_0_and_1_weights_the_pull_as_its_reading_says(real, contact, x64):
    """With every sampled contact at 0.3 or 0.7 (between the dequantised labels): ``"clipped"`` pulls by
    ``r ** c``, so 0.7 is most of a pull and 0.3 some; ``"level"`` pulls fully above 0.5 and not at all below."""
    clips, normaliser, cfg = real
    cfg = replace(cfg, carry=replace(cfg.carry, weight="current", contact=contact))
    ratio = np.log(np.asarray(cfg.carry.planted_scale) / np.asarray(cfg.carry.swing_scale))  # (J, 3)
    f = clips[0].features
    for level in (0.3, 0.7):
        raw = f.pose_vectors().copy()
        raw[:, normaliser.contact] = level
        x = normaliser.poses(raw)[None]
        u = normaliser.controls(f.controls)[None]
        cond = mg.conditioning(cfg, jnp.asarray(x, jnp.float64), jnp.asarray(u, jnp.float64), jnp.zeros((1, 0)))
        pose = jnp.asarray(x[:, cfg.tau :], jnp.float64)
        _, log_r = cfg.carry.affine(cond, cfg.pose_dim, cfg.tau, cfg.control_dim, pose)
        got = np.asarray(log_r)[0][:, np.asarray(cfg.carry.index)]  # (frames, J, 3)
        weight = level if contact == "clipped" else float(level > D.CONTACT_LEVEL)
        np.testing.assert_allclose(got, np.broadcast_to(weight * ratio, got.shape), rtol=1e-9, atol=1e-12)


def test_the_carry_predicts_planted_feet_far_better_than_the_previous_pose(real, x64):
    """On real walks a planted joint moves about 7 cm per frame in the root's frame; the point the carry draws it
    to is within a few millimetres (the median over the three clips' contact frames), and the factor r is small."""
    clips, normaliser, cfg = real
    before, after = [], []
    for clip in clips:
        f = clip.features
        q, _ = _carried(cfg, normaliser, clip)
        x = f.pose_vectors()
        for j, name in enumerate(CARRIED_JOINTS):
            planted = f.contacts[cfg.tau - 1 : -1, j] > 0.5
            cols = [3 * f.skeleton.pose_joints.index(name), 3 * f.skeleton.pose_joints.index(name) + 2]
            before.append(np.linalg.norm((x[cfg.tau :, cols] - x[cfg.tau - 1 : -1, cols])[planted], axis=-1))
            after.append(np.linalg.norm((x[cfg.tau :, cols] - q[:, cols])[planted], axis=-1))
    before, after = np.median(np.concatenate(before)), np.median(np.concatenate(after))
    assert before > 0.03 and after < 0.1 * before, (before, after)
    planted, swing = np.asarray(cfg.carry.planted_scale), np.asarray(cfg.carry.swing_scale)
    assert (planted[:, [0, 2]] < 0.25 * swing[:, [0, 2]]).all(), (planted, swing)


def test_carry_config_round_trips_and_bad_layouts_are_named(real):
    _, normaliser, cfg = real
    train_cfg = TrainConfig(model=cfg, preset="demo", foot_carry=True)
    loaded = TrainConfig.from_dict(json.loads(json.dumps(train_cfg.to_dict())))
    assert loaded == train_cfg and hash(loaded.model) == hash(cfg)
    with pytest.raises(ValueError, match="Toes_R"):
        FootCarry.fit([c.features for c in real[0]], normaliser, [n for n in F.BANDAI_PARENTS if n != "Toes_R"] + ["X"])
    no_contacts = D.Normaliser(normaliser.pose_mean[:-4], normaliser.pose_std[:-4], normaliser.control_mean,
                               normaliser.control_std)
    with pytest.raises(ValueError, match="foot_contacts=true"):
        FootCarry.fit([c.features for c in real[0]], no_contacts, list(F.BANDAI_PARENTS))
    # On in the cpu and demo presets, for MoGlow with contacts; off for the other models and without contacts.
    assert build_config("cpu").foot_carry and build_config("demo").foot_carry and not build_config("paper").foot_carry
    assert build_config("cpu").foot_carry_swing == "acceleration" and build_config("demo").foot_carry_swing == "step"
    assert build_config("demo").foot_carry_weight == "either" and build_config("cpu").foot_carry_weight == "either"
    assert build_config("demo", ["foot_carry=false"]).foot_carry_weight == "previous"  # as saved before the setting
    assert build_config("demo").foot_carry_contact == "level" and build_config("cpu").foot_carry_contact == "level"
    # The cpu preset trains on every clip, the clips' ends out of the loss; the demo keeps whole windows.
    cpu, demo = build_config("cpu"), build_config("demo")
    assert (cpu.min_window_frames, cpu.clip_end_frames, cpu.steps) == (30, 12, 1500)
    assert (demo.min_window_frames, demo.clip_end_frames) == (0, 0)
    lstm = build_config("cpu", model_type="lstm_gauss")  # the presets' padded windows are MoGlow's
    assert (lstm.min_window_frames, lstm.clip_end_frames) == (0, 0)
    assert build_config("demo", ["foot_carry=false"]).foot_carry_contact == "clipped"
    assert not build_config("cpu", model_type="lstm_gauss").foot_carry
    assert not build_config("demo", ["foot_contacts=false"]).foot_carry
    # Without a carry the run's configuration is the one saved before the carry existed (so those runs resume).
    legacy = TrainConfig.from_dict({k: v for k, v in build_config("cpu", ["foot_carry=false"]).to_dict().items()
                                    if k not in ("foot_carry", "foot_carry_swing", "foot_carry_weight",
                                                 "foot_carry_planted_factor", "foot_carry_contact")})
    assert legacy.to_dict() == build_config("cpu", ["foot_carry=false"]).to_dict()
    with pytest.raises(ValueError, match="foot_carry_swing"):
        build_config("cpu", ["foot_carry_swing=velocity"])
    with pytest.raises(ValueError, match="foot_carry_weight"):
        build_config("cpu", ["foot_carry_weight=next"])
    with pytest.raises(ValueError, match="foot_carry_weight"):
        replace(cfg.carry, weight="next")
    with pytest.raises(ValueError, match="foot_carry_contact"):
        build_config("cpu", ["foot_carry_contact=half"])
    with pytest.raises(ValueError, match="foot_carry_contact"):
        replace(cfg.carry, contact="half")
    assert cfg.carry.contact == "clipped"  # a carry saved before the setting reads its contacts as it was trained
    with pytest.raises(ValueError, match="tau >= 1"):
        mg.MoGlowConfig(pose_dim=67, tau=0, carry=cfg.carry)


def test_the_planted_factor_scales_the_planted_spread_only(real):
    """``planted_factor`` multiplies the measured planted spread (a harder pull below 1) and leaves the swinging
    spread; a factor that is not a positive number is named, in the fit and in the training settings."""
    clips, normaliser, cfg = real
    fit = lambda factor: FootCarry.fit([c.features for c in clips], normaliser, clips[0].features.skeleton.pose_joints,
                                       planted_factor=factor)
    half = fit(0.5)
    np.testing.assert_allclose(np.asarray(half.planted_scale), 0.5 * np.asarray(cfg.carry.planted_scale), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(half.swing_scale), np.asarray(cfg.carry.swing_scale), rtol=1e-12)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="foot_carry_planted_factor"):
            fit(bad)
    with pytest.raises(ValueError, match="foot_carry_planted_factor"):
        build_config("demo", ["foot_carry_planted_factor=0"])
    # The setting is a parsed literal, stored as given.
    assert build_config("demo", ["foot_carry_planted_factor=0.5"]).foot_carry_planted_factor == pytest.approx(0.5, rel=1e-15)
    # Without a carry the factor has no effect and takes the value runs saved before it load with.
    assert build_config("demo", ["foot_carry=false"]).foot_carry_planted_factor == pytest.approx(1.0, rel=1e-15)


QUICK = ["steps=4", "batch_size=8", "window_frames=10", "max_clips=8", "hidden=8", "flow_steps=2", "val_every=2",
         "val_windows=8", "checkpoint_every=2", "log_every=1", "warmup=2"]


def test_a_run_with_the_carry_trains_resumes_and_samples(data_dir, feature_cache, tmp_path):
    os.environ["MOGLOW_CACHE"] = str(feature_cache)
    try:
        cfg = build_config("tiny", [*QUICK, "foot_carry=true", "bone_carry=true"])  # with the bone carry too
        run = tmp_path / "run"
        part = trainer.train(cfg, run, data_dir, progress=False, stop_after=2)
        assert part["status"] == "interrupted"
        saved = Run(run).config()
        assert saved.model.carry is not None and saved.foot_carry
        assert saved.model.carry.contact_index == (63, 64, 65, 66)
        assert saved.model.bone_carry is not None and len(saved.model.bone_carry.length) == 6
        rest = trainer.train(cfg, run, data_dir, progress=False, resume=True)
        assert rest["status"] == "finished" and rest["step"] == 4
        assert Run(run).config().model.bone_carry == saved.model.bone_carry  # kept on resume
        out = tmp_path / "sample"
        assert cli.main(["sample", "--run", str(run), "--out", str(out), "--path", "straight", "--frames", "30",
                         "--render-frames", "0", "--samples", "1"]) == 0
        assert np.isfinite(np.load(out / "samples.npz")["world_positions"]).all()
        with pytest.raises(ValueError, match="MoGlow setting"):
            trainer.train(build_config("tiny", ["steps=2", "max_clips=8", "foot_carry=true", "model_type=lstm_mse"]),
                          tmp_path / "b", data_dir, progress=False)
    finally:
        os.environ.pop("MOGLOW_CACHE", None)
