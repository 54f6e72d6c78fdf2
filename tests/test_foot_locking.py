"""Foot locking: planted feet stay still, bone lengths are kept, the root moves by a bounded amount."""

import numpy as np
import pytest

from moglow_jax.data import features as F
from moglow_jax.data.bvh import read_bvh
from moglow_jax.synthesis import foot_locking as L

CLIP = "dataset-2_walk_normal_001"


@pytest.fixture(scope="module")
def walk(data_dir):
    bvh = read_bvh(data_dir / "ds2" / f"{CLIP}.bvh.gz")
    skeleton = F.Skeleton.from_bvh(bvh)
    world = F.world_positions(bvh, skeleton, 20.0)
    return world, F.featurise(world, skeleton), list(skeleton.pose_joints)


def _skating(world, joints, amplitude=0.03):
    """The same walk with every foot sliding back and forth by ``amplitude`` metres (knee, ankle and toe moved)."""
    out = world.copy()
    t = np.arange(len(world)) / 20.0
    for side in "LR":
        for name in (f"LowerLeg_{side}", f"Foot_{side}", f"Toes_{side}"):
            out[:, joints.index(name), 0] += amplitude * np.sin(2 * np.pi * 1.3 * t)
    return out


def _ground_speed(p):
    return np.hypot(*np.diff(p[:, [0, 2]], axis=0).T) * 20.0


def test_planted_feet_stay_still_and_bones_keep_their_length(walk):
    world, feats, joints = walk
    skating = _skating(world, joints)
    locked, report = L.lock_feet(skating, joints, 20.0, feats.contacts)
    weight, _ = L.contact_weights(feats.contacts, L.LockSettings().blend_frames)
    for k, name in enumerate(F.CONTACT_JOINTS):
        j = joints.index(name)
        held = (weight[1:, k] == 1) & (weight[:-1, k] == 1)  # consecutive frames of one contact
        assert held.sum() > 20
        before, after = _ground_speed(skating[:, j])[held], _ground_speed(locked[:, j])[held]
        real = _ground_speed(world[:, j])[held]
        assert before.mean() > 0.1, before.mean()  # the input skates
        if name.startswith("Toes"):  # a planted toe is pinned (exactly, but where its leg cannot reach the pin)
            assert np.median(after) < 1e-9 and after.max() < 0.01, (name, after.max())
        else:  # the heel, where the toe is down too, turns with the foot about the toe, as in the capture
            assert after.mean() < real.mean() + 0.01, (name, after.mean(), real.mean())
    for side in "LR":
        for a, b in ((f"UpperLeg_{side}", f"LowerLeg_{side}"), (f"LowerLeg_{side}", f"Foot_{side}"),
                     (f"Foot_{side}", f"Toes_{side}")):
            length = lambda w: np.linalg.norm(w[:, joints.index(b)] - w[:, joints.index(a)], axis=-1)
            np.testing.assert_allclose(length(locked), length(skating), rtol=1e-5)
    hips = joints.index("Hips")
    shift = np.linalg.norm(locked[:, hips] - skating[:, hips], axis=-1)
    assert shift.max() <= 0.05 + 1e-6 and report["root_shift_max_m"] == pytest.approx(shift.max(), abs=1e-6)
    assert report["bone_stretch_max"] < 1e-5
    np.testing.assert_allclose(locked[..., 1], skating[..., 1], atol=0.05)  # heights barely move


def test_without_contacts_nothing_moves_and_bad_input_is_named(walk):
    world, feats, joints = walk
    locked, report = L.lock_feet(world, joints, 20.0, np.zeros_like(feats.contacts))
    np.testing.assert_allclose(locked, world, atol=1e-9)
    assert report["root_shift_max_m"] < 1e-9
    with pytest.raises(ValueError, match=r"contacts must have shape \(\d+, 4\)"):
        L.lock_feet(world, joints, 20.0, feats.contacts[:-1])
    with pytest.raises(ValueError, match="no joint"):
        L.lock_feet(world[:, :4], joints[:4], 20.0)


def test_contact_weights_ramp_in_and_out():
    c = np.zeros((20, 4))
    c[8:12, 0] = 1
    w, run = L.contact_weights(c, blend_frames=3)
    np.testing.assert_allclose(w[4:16, 0], [0, 0.25, 0.5, 0.75, 1, 1, 1, 1, 0.75, 0.5, 0.25, 0])
    assert (run[5:15, 0] == 0).all() and (run[:, 1:] == -1).all()


def test_flickering_contacts_are_cleaned():
    c = np.zeros((16, 1))
    c[2:6] = c[7:10] = 1  # a one-frame break: filled
    c[13] = 1  # a one-frame contact: dropped
    out = L.clean_contacts(c, max_gap=2, min_length=2)
    np.testing.assert_array_equal(out[:, 0], (np.arange(16) >= 2) & (np.arange(16) < 10))
