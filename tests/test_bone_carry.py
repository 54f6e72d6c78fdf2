"""The bone carry: a bijection with the log-determinant autodiff finds, that draws carried joints toward their bones'
lengths, inside MoGlow's exact likelihood."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax.models.bone_carry import BoneCarry

# A chain root -> a -> b (b's parent carried too) and a joint c off the root; 4 joints x 3 features + 2 others.
PARENTS = [-1, 0, 1, 0]
LENGTHS = (0.3, 0.25)


def _carry(ratio=0.1, dim=14):
    rng = np.random.default_rng(0)
    mean, std = rng.normal(size=(4, 3)) * 0.1, rng.uniform(0.05, 0.3, size=(4, 3))
    idx = np.arange(12).reshape(4, 3)
    return BoneCarry(index=(idx[1], idx[2]), parent_index=(idx[0], idx[1]), mean=(mean[1], mean[2]), std=(std[1], std[2]),
                     parent_mean=(mean[0], mean[1]), parent_std=(std[0], std[1]), length=LENGTHS, ratio=ratio), mean, std


def _pose(carry_stats, lengths_scale, rng):
    """Normalised features of a pose whose carried bones are ``lengths_scale`` times their lengths."""
    mean, std = carry_stats
    p = np.zeros((4, 3))
    p[0] = rng.normal(size=3) * 0.05
    for j, parent in ((1, 0), (2, 1)):
        u = rng.normal(size=3)
        p[j] = p[parent] + LENGTHS[j - 1] * lengths_scale[j - 1] * u / np.linalg.norm(u)
    p[3] = rng.normal(size=3)
    return np.concatenate([((p - mean) / std).ravel(), rng.normal(size=2)])


@pytest.mark.parametrize("ratio", [0.1, 0.5, 1.0])
def test_bone_carry_is_a_bijection_with_the_autodiff_log_determinant(ratio, x64):
    carry, mean, std = _carry(ratio)
    rng = np.random.default_rng(1)
    x = jnp.asarray(_pose((mean, std), (1.03, 0.9), rng))
    f, log_det = carry.normalise(x)
    np.testing.assert_allclose(carry.generate(f), x, atol=1e-12)
    jac = jax.jacfwd(lambda v: carry.normalise(v)[0])(x)
    np.testing.assert_allclose(float(log_det), np.linalg.slogdet(np.asarray(jac))[1], rtol=1e-10, atol=1e-10)
    # Batched: the same per frame.
    batch = jnp.stack([x, jnp.asarray(_pose((mean, std), (0.95, 1.1), rng))])
    fb, ldb = carry.normalise(batch)
    np.testing.assert_allclose(fb[0], f, atol=1e-12)
    np.testing.assert_allclose(ldb[0], log_det, atol=1e-12)


def test_a_carried_bone_is_drawn_to_its_length_by_the_ratio_in_log_length(x64):
    carry, mean, std = _carry(0.1)
    rng = np.random.default_rng(2)
    y = jnp.asarray(_pose((mean, std), (1.2, 0.8), rng))  # the flow's side: bones 20% long and 20% short
    x = np.asarray(carry.generate(y))
    pos = (x[:12].reshape(4, 3) * std) + mean
    flow = (np.asarray(y)[:12].reshape(4, 3) * std) + mean
    np.testing.assert_allclose(np.linalg.norm(pos[1] - pos[0]), 0.3 * 1.2**0.1, rtol=1e-12)
    # A child is placed from its posed parent: its flow-side distance is measured from there.
    rho = np.linalg.norm(flow[2] - pos[1])
    np.testing.assert_allclose(np.linalg.norm(pos[2] - pos[1]), 0.25 * (rho / 0.25) ** 0.1, rtol=1e-12)
    d_in, d_out = flow[1] - flow[0], pos[1] - pos[0]
    np.testing.assert_allclose(d_out / np.linalg.norm(d_out), d_in / np.linalg.norm(d_in), atol=1e-12)  # direction kept
    np.testing.assert_allclose(x[12:], np.asarray(y)[12:])  # other features pass
    np.testing.assert_allclose(pos[3], flow[3])


def test_bone_carry_settings_are_checked():
    carry, *_ = _carry()
    with pytest.raises(ValueError, match="bone_carry_ratio"):
        BoneCarry(**{**carry.__dict__, "ratio": 0.0})
    with pytest.raises(ValueError, match="3 features"):
        BoneCarry(**{**carry.__dict__, "index": ((0, 1),)})
    with pytest.raises(ValueError, match="bone_carry_order must be one of before_foot_carry, after_foot_carry"):
        BoneCarry(**{**carry.__dict__, "order": "sideways"})
    from moglow_jax.runs.config import build_config

    with pytest.raises(ValueError, match="bone_carry_order .* got 'sideways'"):
        build_config("tiny", ["bone_carry=true", "bone_carry_order=sideways"])


FEET = ("Foot_L", "Toes_L", "Foot_R", "Toes_R")


@pytest.mark.parametrize("order", ["before_foot_carry", "after_foot_carry"])
def test_moglow_with_both_carries_inverts_its_samples_on_real_motion(order, data_dir, feature_cache, x64, monkeypatch):
    from moglow_jax.data import dataset as D
    from moglow_jax.data.rig import capture_rig
    from moglow_jax.models import moglow as mg
    from moglow_jax.models.bone_carry import DEFAULT_JOINTS
    from moglow_jax.models.foot_carry import FootCarry

    monkeypatch.setenv("MOGLOW_CACHE", str(feature_cache))
    path = data_dir / "ds2" / "dataset-2_walk_normal_001.bvh.gz"
    clips = D.load_clips([path])
    normaliser = D.Normaliser.fit(clips)
    joints = clips[0].features.skeleton.pose_joints
    carried = DEFAULT_JOINTS + (FEET if order == "after_foot_carry" else ())
    bone = BoneCarry.fit([c.features for c in clips], normaliser, joints, capture_rig(path).pose_parents(),
                         joints=carried, order=order)
    foot = FootCarry.fit([c.features for c in clips], normaliser, joints, weight="current", joint="foot")
    cfg = mg.preset("tiny", pose_dim=normaliser.feature_dim, carry=foot, bone_carry=bone, flow_steps=2, hidden=8)
    x = jnp.asarray(normaliser.poses(clips[0].features.pose_vectors())[None, :40], jnp.float64)
    u = jnp.asarray(normaliser.controls(clips[0].features.controls)[None, :40], jnp.float64)
    params = mg.init(cfg, jax.random.PRNGKey(0), x, u, dtype=jnp.float64)
    z = mg.encode(cfg, params, x, u)
    again = mg.sample_from_latents(cfg, params, z, u, x[:, : cfg.tau])
    np.testing.assert_allclose(np.asarray(again)[:, -z.shape[1]:], np.asarray(x)[:, cfg.tau:], atol=1e-8)
    assert np.isfinite(float(mg.nll(cfg, params, x, u)))
    # The two carries' log-determinant in this order, against autodiff, for a frame (its conditioning fixed).
    cond = mg.conditioning(cfg, x, u, jnp.zeros((1, cfg.global_dim)))[0, 5]
    frame = x[0, cfg.tau + 5]
    _, log_det = mg.carry_normalise(cfg, frame, cond)
    jac = jax.jacfwd(lambda v: mg.carry_normalise(cfg, v, cond)[0])(frame)
    np.testing.assert_allclose(float(log_det), np.linalg.slogdet(np.asarray(jac))[1], rtol=1e-9, atol=1e-9)
    # Generated from a noisy flow output, every carried bone comes out nearer its length than the flow put it (in
    # the later order the feet too, whatever the foot carry did to them).
    y = x[0, cfg.tau:] + 0.3 * jax.random.normal(jax.random.PRNGKey(1), x[0, cfg.tau:].shape, jnp.float64)
    conds = mg.conditioning(cfg, x, u, jnp.zeros((1, cfg.global_dim)))[0]
    out = mg.carry_generate(cfg, y, conds)
    metres = lambda v: np.asarray(normaliser.unposes(np.asarray(v)))[:, : 3 * len(joints)].reshape(len(v), -1, 3)
    parents = capture_rig(path).pose_parents()
    for name, length in zip([joints[i // 3] for i in np.asarray(bone.index)[:, 0]], bone.length):
        j = list(joints).index(name)
        off = lambda v: np.abs(np.linalg.norm(metres(v)[:, j] - metres(v)[:, parents[j]], axis=-1) - length)
        assert np.median(off(out)) < 0.5 * np.median(off(y)), name
    with pytest.raises(ValueError, match="not in the pose: \\['Toe_L'\\]"):
        BoneCarry.fit([c.features for c in clips], normaliser, joints, capture_rig(path).pose_parents(),
                      joints=("Toe_L",))
    # The heels and toes carried too (after the bone carry, the foot carry): still the model's inverse.
    feet = BoneCarry.fit([c.features for c in clips], normaliser, joints, capture_rig(path).pose_parents(),
                         joints=("LowerLeg_L", "Foot_L", "Toes_L", "Hand_R"))
    cfg = mg.preset("tiny", pose_dim=normaliser.feature_dim, carry=foot, bone_carry=feet, flow_steps=2, hidden=8)
    params = mg.init(cfg, jax.random.PRNGKey(1), x, u, dtype=jnp.float64)
    again = mg.sample_from_latents(cfg, params, mg.encode(cfg, params, x, u), u, x[:, : cfg.tau])
    np.testing.assert_allclose(np.asarray(again)[:, -z.shape[1]:], np.asarray(x)[:, cfg.tau:], atol=1e-8)
