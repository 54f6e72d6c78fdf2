"""Features, reconstruction and augmentation, on real clips."""

from __future__ import annotations

import numpy as np
import pytest

from moglow_jax.data import features as F
from moglow_jax.data.bvh import read_bvh

from .conftest import DATA_DIR

CLIPS = ["dataset-2_walk-turn-left_normal_003", "dataset-2_run_active_001", "dataset-2_walk_elderly_002"]


@pytest.fixture(scope="module", params=CLIPS)
def clip(request, data_dir):
    bvh = read_bvh(data_dir / "ds2" / f"{request.param}.bvh.gz")
    skeleton = F.Skeleton.from_bvh(bvh)
    world = F.world_positions(bvh, skeleton, 20.0)
    return F.featurise(world, skeleton), world, bvh


def test_shapes_units_and_conventions(clip):
    feats, world, bvh = clip
    assert feats.poses.shape[1:] == (21, 3) and feats.pose_vectors().shape[1] == 63 + 4
    assert feats.contacts.shape == (feats.num_frames, 4) and set(np.unique(feats.contacts)) <= {0.0, 1.0}
    joints, contacts = F.split_pose_vectors(feats.pose_vectors(), 4)
    np.testing.assert_array_equal(joints, feats.poses)
    np.testing.assert_array_equal(contacts, feats.contacts)
    assert feats.num_frames == int(np.floor((bvh.num_frames - 1) / bvh.fps * 20 + 1e-9)) + 1
    names = feats.skeleton.pose_joints
    # Metres: hips around hip height; left joints on +X of the local frame; the root moves forward.
    assert 0.6 < feats.poses[:, names.index("Hips"), 1].mean() < 1.1
    assert feats.poses[:, names.index("UpperLeg_L"), 0].mean() > 0 > feats.poses[:, names.index("UpperLeg_R"), 0].mean()
    assert feats.controls[:, 1].mean() > 0.02  # metres per frame forward


def test_reconstruction_matches_resampled_world_positions(clip):
    feats, world, _ = clip
    assert np.max(np.abs(F.reconstruct(feats) - world)) < 1e-3  # 1 mm


def test_turn_direction_sign():
    """A walk-turn-left clip turns toward +dtheta (left) by about 90 degrees."""
    bvh = read_bvh(DATA_DIR / "ds2" / f"{CLIPS[0]}.bvh.gz") if (DATA_DIR / "ds2").exists() else pytest.skip("no data")
    feats = F.bvh_features(bvh)
    assert 60 < np.degrees(feats.controls[1:, 2].sum()) < 120


def test_mirror_and_reverse_are_involutions(clip):
    feats, _, _ = clip
    for op in (F.mirror, F.time_reverse):
        twice = op(op(feats))
        for a, b in [(twice.poses, feats.poses), (twice.root, feats.root), (twice.controls, feats.controls),
                     (twice.contacts, feats.contacts)]:
            np.testing.assert_allclose(a, b, atol=1e-12)
    assert not np.allclose(F.mirror(feats).poses, feats.poses)


def test_mirrored_controls_equal_controls_recomputed_from_mirrored_trajectory(clip):
    feats, world, _ = clip
    m = F.mirror(feats)
    np.testing.assert_allclose(m.controls[1:], F.controls_from_root(m.root)[1:], atol=1e-12)
    # And mirroring the world motion then featurising gives the same as mirroring the features.
    order = feats.skeleton.mirror_order()
    mirrored_world = world[:, order] * np.array([-1.0, 1.0, 1.0])
    again = F.featurise(mirrored_world, feats.skeleton)
    np.testing.assert_allclose(again.poses, m.poses, atol=1e-9)
    np.testing.assert_allclose(again.controls, m.controls, atol=1e-9)
    np.testing.assert_array_equal(again.contacts, m.contacts)  # the left foot's contacts become the right's
    # The reconstruction of mirrored features is the mirrored world motion.
    np.testing.assert_allclose(F.reconstruct(m), mirrored_world, atol=1e-9)


def test_reversed_controls_recomputed_and_reconstruct(clip):
    feats, world, _ = clip
    r = F.time_reverse(feats)
    np.testing.assert_allclose(F.reconstruct(r), world[::-1], atol=1e-9)
    # Walking backwards: the forward displacement changes sign.
    assert np.sign(r.controls[:, 1].mean()) == -np.sign(feats.controls[:, 1].mean())


def test_resample_hits_original_samples():
    x = np.arange(31, dtype=float)[:, None] * np.array([[1.0, 2.0]])
    y = F.resample(x, 30.0, 20.0)
    assert y.shape == (21, 2)
    np.testing.assert_allclose(y[::2], x[::3])  # every second output frame is an input frame
    np.testing.assert_allclose(y[1], x[1] * 1.5)


def test_integrate_inverts_controls():
    rng = np.random.default_rng(0)
    root = np.cumsum(rng.normal(size=(50, 3)) * [0.05, 0.05, 0.1], axis=0)
    np.testing.assert_allclose(F.integrate_controls(F.controls_from_root(root), root[0]), root, atol=1e-12)


def test_root_smoothing_keeps_reconstruction_and_removes_the_gait_from_the_controls(clip):
    """With MoGlow's smoothed root (the default) the features still reconstruct the motion exactly, the per-frame
    control no longer oscillates with the steps (its frame-to-frame change shrinks), and the hips' sway moves into
    the pose."""
    _, world, bvh = clip
    skeleton = F.Skeleton.from_bvh(bvh)
    plain = F.featurise(world, skeleton, F.FeatureSettings(root_sigma_s=0.0))
    smooth = F.featurise(world, skeleton)
    np.testing.assert_allclose(F.reconstruct(smooth), world, atol=1e-9)
    wobble = lambda f: np.abs(np.diff(f.controls[:, :2], axis=0)).mean()
    assert wobble(smooth) < 0.7 * wobble(plain)  # a 3 s run: 0.63x; walks less
    hips = skeleton.pose_joints.index("Hips")
    assert np.abs(plain.poses[:, hips, [0, 2]]).max() < 1e-9 < np.abs(smooth.poses[:, hips, [0, 2]]).max()


def test_contacts_follow_their_definition_on_real_clips(clip):
    """Each contact is recomputed here from the world positions by the documented rule (height below the joint's
    threshold, horizontal speed by central differences below 0.25 m/s), and planted toes are common in walks."""
    feats, world, _ = clip
    names = feats.skeleton.pose_joints
    for k, joint in enumerate(F.CONTACT_JOINTS):
        p = world[:, names.index(joint)]
        v = np.zeros(len(p))
        v[1:-1] = np.hypot(p[2:, 0] - p[:-2, 0], p[2:, 2] - p[:-2, 2]) / 2 * feats.fps
        v[0], v[-1] = np.hypot(*(p[1] - p[0])[[0, 2]]) * feats.fps, np.hypot(*(p[-1] - p[-2])[[0, 2]]) * feats.fps
        limit = 0.14 if joint.startswith("Foot") else 0.065
        want = (p[:, 1] < limit) & (v < 0.25)
        on_the_edge = (np.abs(v - 0.25) < 1e-9) | (np.abs(p[:, 1] - limit) < 1e-9)  # float rounding may go either way
        np.testing.assert_array_equal(feats.contacts[~on_the_edge, k], want[~on_the_edge].astype(float))
    toes, speed = feats.contacts[:, [1, 3]].mean(), feats.controls[:, 1].mean() * feats.fps
    assert 0.3 < toes < 0.75 if speed < 1.8 else toes < 0.5, (toes, speed)  # walking: about half; running: less


def test_legacy_features_are_the_previous_representation(clip):
    """Runs saved before MoGlow's smoothing and the contacts read the features they were trained on: the hips'
    own projection as the root (its local x and z are zero) and 63 pose features."""
    feats, world, bvh = clip
    old = F.featurise(world, F.Skeleton.from_bvh(bvh), F.LEGACY_FEATURES)
    hips = old.skeleton.pose_joints.index("Hips")
    assert old.contacts is None and old.pose_vectors().shape[1] == 63
    assert np.abs(old.poses[:, hips, [0, 2]]).max() < 1e-9 < np.abs(feats.poses[:, hips, [0, 2]]).max()


def test_reflected_ends_keep_a_constant_velocity_track_and_truncated_ends_lag():
    """Point reflection continues a straight track at constant speed, so its Gaussian changes nothing, at the ends
    included; the renormalised kernel pulls the ends inward (the first frame ahead, the last behind)."""
    track = np.stack([np.linspace(0.0, 3.0, 40), np.linspace(1.0, -1.0, 40)], axis=-1)
    np.testing.assert_allclose(F.smooth_track(track, 4.0, "reflect"), track, atol=1e-12)
    cut = F.smooth_track(track, 4.0, "truncate")
    assert cut[0, 0] > track[0, 0] + 0.1 and cut[-1, 0] < track[-1, 0] - 0.1
    np.testing.assert_allclose(cut[12:-12], track[12:-12], atol=1e-12)  # 3 sigma away from the ends: the same
    ext = F.reflect_ends(track[:3], 5)  # a pad longer than the clip is cut to F - 1 frames
    assert ext.shape == (7, 2)
    np.testing.assert_allclose(ext[:2], 2 * track[:1] - track[2:0:-1], atol=1e-12)
    # About the trend: a sway about a straight line is mirrored about the line, not about its last sample.
    sway = track + 0.02 * np.sin(np.arange(40) * 2 * np.pi / 10)[:, None]
    trend = F.reflect_ends(sway, 10, about_trend=True)
    np.testing.assert_allclose(F.reflect_ends(track, 10, about_trend=True), F.reflect_ends(track, 10), atol=1e-12)
    fitted = np.polyfit(np.arange(11), sway[:11], 1)[1]  # the line through the first 11 frames, at frame 0
    np.testing.assert_allclose(trend[:10], 2 * fitted - sway[10:0:-1], atol=1e-12)
    with pytest.raises(ValueError, match="root_ends: expected one of reflect, truncate"):
        F.FeatureSettings(root_ends="mirror")


def test_reflected_root_ends_reconstruct_and_keep_the_hips_on_the_root_at_the_ends(clip):
    """With ``root_ends="reflect"`` the features still reconstruct the motion exactly, the frames 3 sigma away
    from the ends are those of the truncated smoothing, and at a clip's ends the hips stay near the root (under
    5 cm, where the truncated root is left 10-40 cm behind or ahead in walks and runs)."""
    _, world, bvh = clip
    skeleton = F.Skeleton.from_bvh(bvh)
    cut = F.featurise(world, skeleton, F.FeatureSettings(root_ends="truncate"))
    ref = F.featurise(world, skeleton, F.FeatureSettings(root_ends="reflect"))
    np.testing.assert_allclose(F.reconstruct(ref), world, atol=1e-9)
    np.testing.assert_allclose(ref.root[12:-12, :2], cut.root[12:-12, :2], atol=1e-9)
    np.testing.assert_allclose(ref.controls[13:-12], cut.controls[13:-12], atol=1e-9)  # headings: up to 2 pi apart
    hips = skeleton.pose_joints.index("Hips")
    ahead = lambda f: np.abs(f.poses[[0, -1], hips, 2]).max()
    assert ahead(ref) < 0.05 < ahead(cut), (ahead(ref), ahead(cut))
