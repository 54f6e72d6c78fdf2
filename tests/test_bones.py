"""Bone lengths: a motion put on fixed lengths has exactly those lengths, keeps its bones' directions and its
root, and a stretch report says how far a motion's bones are off."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from moglow_jax.data import bones
from moglow_jax.data.features import BANDAI_PARENTS, parent_indices

PARENTS = parent_indices(list(BANDAI_PARENTS))


@given(seed=st.integers(0, 2**31 - 1), frames=st.sampled_from([1, 7]))
def test_make_rigid_sets_lengths_and_keeps_directions(seed, frames):
    rng = np.random.default_rng(seed)
    world = rng.normal(0, 0.3, (2, frames, len(PARENTS), 3))
    lengths = np.r_[np.nan, rng.uniform(0.02, 0.5, len(PARENTS) - 1)]
    out = bones.make_rigid(world, PARENTS, lengths)
    got = bones.bone_lengths(out, PARENTS)
    np.testing.assert_allclose(got[..., 1:], np.broadcast_to(lengths[1:], got[..., 1:].shape), rtol=1e-12)
    np.testing.assert_allclose(out[..., 0, :], world[..., 0, :], atol=0)  # the root stays
    for j, p in enumerate(PARENTS):
        if p >= 0:
            a, b = world[..., j, :] - world[..., p, :], out[..., j, :] - out[..., p, :]
            cos = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
            np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    np.testing.assert_allclose(bones.make_rigid(out, PARENTS, lengths), out, atol=1e-12)  # rigid input: unchanged


def test_legs_keep_their_toes_where_they_can_reach_them():
    joints = list(BANDAI_PARENTS)
    rng = np.random.default_rng(1)
    lengths = np.r_[np.nan, np.full(len(PARENTS) - 1, 0.1)]
    lengths[[joints.index(n) for side in "LR" for n in (f"LowerLeg_{side}", f"Foot_{side}")]] = 0.4
    # A standing figure on these lengths, its joints then moved by up to 2 cm: a stretched but reachable pose.
    rest = bones.make_rigid(np.tile(rng.normal(0, 0.1, (1, len(PARENTS), 3)), (6, 1, 1)), PARENTS, lengths)
    moved = rest + rng.uniform(-0.02, 0.02, rest.shape)
    legs = bones.leg_chains(joints)
    out = bones.make_rigid(moved, PARENTS, lengths, legs)
    got = bones.bone_lengths(out, PARENTS)[:, 1:]
    np.testing.assert_allclose(got, np.broadcast_to(lengths[1:], got.shape), rtol=1e-9)
    toes = [leg[3] for leg in legs]
    assert len(legs) == 2
    np.testing.assert_allclose(out[:, toes], moved[:, toes], atol=1e-12)  # a planted toe stays planted
    plain = bones.make_rigid(moved, PARENTS, lengths)
    assert np.abs(plain[:, toes] - moved[:, toes]).max() > 1e-3  # directions alone would move it


def test_stretch_reports_the_bones_off_their_length():
    rng = np.random.default_rng(0)
    lengths = np.r_[np.nan, rng.uniform(0.05, 0.4, len(PARENTS) - 1)]
    rigid = bones.make_rigid(rng.normal(0, 0.3, (50, len(PARENTS), 3)), PARENTS, lengths)
    report = bones.stretch(rigid, PARENTS)
    assert report["bone_dev_max_m"] < 1e-9 and report["bone_stretched_frames"] == 0  # a share of frames: none
    toe = list(BANDAI_PARENTS).index("Toes_L")
    stretched = rigid.copy()
    stretched[:5, toe] += 0.05 * (rigid[:5, toe] - rigid[:5, PARENTS[toe]]) / lengths[toe]  # 5 cm longer in 5 frames
    report = bones.stretch(stretched, PARENTS)
    assert report["bone_dev_max_m"] == pytest.approx(0.05, abs=1e-9)
    assert report["bone_stretched_frames"] == pytest.approx(0.1)
    # Against given lengths, or over a list of motions of different lengths.
    assert bones.stretch([stretched, rigid[:20]], PARENTS, lengths)["bone_stretched_frames"] == pytest.approx(5 / 70)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match=r"positions must have shape \(\.\.\., frames, 21, 3\)"):
        bones.bone_lengths(np.zeros((4, 20, 3)), PARENTS)
    with pytest.raises(ValueError, match=r"lengths must have shape \(21,\)"):
        bones.make_rigid(np.zeros((4, 21, 3)), PARENTS, np.ones(20))
    with pytest.raises(ValueError, match="do not form a tree"):
        bones.make_rigid(np.zeros((4, 3, 3)), [1, 2, 0], np.ones(3))
    with pytest.raises(ValueError, match="must be finite"):
        bones.make_rigid(np.zeros((4, 21, 3)), PARENTS, np.r_[np.nan, np.full(20, np.nan)])
