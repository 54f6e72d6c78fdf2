"""Foot locking: planted feet stay still, bone lengths are kept, the root moves by a bounded amount."""

import numpy as np
import pytest

from moglow_jax.data import features as F
from moglow_jax.data.bvh import read_bvh
from moglow_jax.evaluation import metrics as M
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


def _run_pins(ground: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """``(F, 2)``: for each frame in contact the mean ground position of its run of contact frames (NaN elsewhere)."""
    out = np.full(ground.shape, np.nan)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], contact.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        out[a:b] = ground[a:b].mean(0)
    return out


def test_planted_feet_stay_still_and_bones_keep_their_length(walk):
    world, feats, joints = walk
    skating = _skating(world, joints, amplitude=0.06)  # up to 0.5 m/s, twice the skating threshold
    settings = L.LockSettings()
    locked, report = L.lock_feet(skating, joints, 20.0, feats.contacts)
    contacts = L.clean_contacts(feats.contacts, settings.max_gap_frames, settings.min_contact_frames)
    weight, _ = L.contact_weights(contacts, settings.blend_frames)
    for k, name in enumerate(F.CONTACT_JOINTS):
        j = joints.index(name)
        # A toe is held within the pin radius of its pin; so is a heel where its toe has no weight (where the toe
        # is down the foot turns about it, as in the capture; this walk has no such heel frames).
        toe_weight = weight[:, F.CONTACT_JOINTS.index(name.replace("Foot", "Toes"))]
        held = (contacts[:, k] > 0.5) & (name.startswith("Toes") | (toe_weight == 0))
        if name.startswith("Toes"):
            assert held.sum() > 10, name
        if not held.any():
            continue
        pins = _run_pins(skating[:, j][:, [0, 2]], contacts[:, k] > 0.5)
        off_before = np.linalg.norm(skating[held, j][:, [0, 2]] - pins[held], axis=-1)
        off_after = np.linalg.norm(locked[held, j][:, [0, 2]] - pins[held], axis=-1)
        assert off_before.max() > 2 * settings.pin_radius_m, (name, off_before.max())  # the input slides off its pin
        assert off_after.max() <= settings.pin_radius_m + 1e-6, (name, off_after.max())
    # Skating (a toe faster than the metric's threshold) in the pairs of frames the contacts hold: gone.
    for k in (F.CONTACT_JOINTS.index("Toes_L"), F.CONTACT_JOINTS.index("Toes_R")):
        pairs = (contacts[1:, k] > 0.5) & (contacts[:-1, k] > 0.5)
        j = joints.index(F.CONTACT_JOINTS[k])
        before, after = _ground_speed(skating[:, j])[pairs], _ground_speed(locked[:, j])[pairs]
        assert (before > M.SKATE_SPEED_MS).sum() > 5 and (after > M.SKATE_SPEED_MS).sum() == 0, (before, after)
        assert after.mean() <= 0.5 * before.mean(), (before.mean(), after.mean())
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


def test_locking_leaves_capture_alone(data_dir):
    """Clean capture, its contacts found in its positions, comes out of locking nearly as it went in: every joint
    within 1 cm in 99% of frames and 3 cm always, the hips within 1 cm; a heel lifts while its toe stays down."""
    names = (data_dir / "splits" / "test.txt").read_text().split()
    disp, hips_shift, lifted = [], 0.0, 0
    for name in names[:: len(names) // 12][:12]:
        bvh = read_bvh(data_dir / name)
        skeleton = F.Skeleton.from_bvh(bvh)
        world = F.world_positions(bvh, skeleton, 20.0)
        joints = list(skeleton.pose_joints)
        locked, report = L.lock_feet(world, joints, 20.0)
        disp.append(np.linalg.norm(locked - world, axis=-1).ravel())
        hips_shift = max(hips_shift, report["root_shift_max_m"])
        contacts = F.foot_contacts(world, skeleton, 20.0)
        for side in "LR":
            heel, toe = joints.index(f"Foot_{side}"), joints.index(f"Toes_{side}")
            rolling = (contacts[:, F.CONTACT_JOINTS.index(f"Toes_{side}")] > 0.5) & (
                contacts[:, F.CONTACT_JOINTS.index(f"Foot_{side}")] < 0.5)
            rising = rolling[1:] & (np.diff(world[:, heel, 1]) > 0.002)
            lifted += int(rising.sum())
            np.testing.assert_allclose(np.diff(locked[:, heel, 1])[rising], np.diff(world[:, heel, 1])[rising],
                                       atol=1e-9)
            np.testing.assert_allclose(locked[:, toe, 1], world[:, toe, 1], atol=1e-9)
    disp = np.concatenate(disp)
    assert np.percentile(disp, 99) <= 0.01 and disp.max() <= 0.03, (np.percentile(disp, 99), disp.max())
    assert hips_shift <= 0.01, hips_shift
    assert lifted > 50, lifted  # the check above saw heels lifting off a planted toe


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
