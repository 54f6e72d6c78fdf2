"""The naturalness judge is a judge: it cannot tell real motion from real motion, it tells real motion from real
motion with 1 cm of noise or with less arm swing, and it tells an early checkpoint's samples from capture."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from moglow_jax import cli
from moglow_jax.data import bones
from moglow_jax.data.features import BANDAI_PARENTS, parent_indices
from moglow_jax.evaluation import naturalness as N
from moglow_jax.evaluation import naturalness_features as NF


@given(seed=st.integers(0, 2**31 - 1), n=st.sampled_from([5, 40]))
def test_auc_is_the_probability_a_generated_window_scores_higher(seed, n):
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(seed)
    labels = np.r_[np.zeros(n), np.ones(n + 3)]
    scores = np.round(rng.normal(labels * 0.5, 1.0), 1)  # rounded: ties count half
    assert N.auc(scores, labels) == pytest.approx(roc_auc_score(labels, scores), abs=1e-12)
    groups = np.arange(len(labels)) % 7
    low, high = N.bootstrap_interval(scores, labels, groups, 200, seed)
    assert low <= N.auc(scores, labels) <= high
    assert N.bootstrap_interval(labels, labels, groups, 50, seed) == (1.0, 1.0)


def test_window_features_and_the_arm_swing_change():
    joints = list(BANDAI_PARENTS)
    parents = parent_indices(joints)
    rng = np.random.default_rng(0)
    t = np.arange(100)[:, None, None] / 20.0
    local = bones.make_rigid(rng.normal(0, 0.3, (1, len(joints), 3)) + 0.05 * np.sin(2 * np.pi * t + rng.normal(size=(1, 21, 3))),
                             parents, np.r_[np.nan, np.full(20, 0.2)])
    feats, measures = NF.window_features(local, local, joints, parents, 20.0, 40, 20)
    assert {k: v.shape for k, v in feats.items()} == {"pose": (4, 126), "dynamics": (4, 189), "skeleton": (4, 40),
                                                      "feet": (4, 20)}
    assert measures.shape == (4, 21, 4) and (measures > 0).all()
    swung = N.with_arm_swing(local, joints, parents, 0.8)
    np.testing.assert_allclose(bones.bone_lengths(swung, parents)[:, 1:], 0.2, atol=1e-12)  # only the swing changes
    hand = joints.index("Hand_L")
    spread = lambda x: NF.window_features(x, x, joints, parents, 20.0, 40, 20)[1][:, hand, 0].mean()
    assert spread(swung) < spread(local)
    np.testing.assert_array_equal(swung[:, joints.index("Hips")], local[:, joints.index("Hips")])
    assert NF.window_features(local[:30], local[:30], joints, parents, 20.0, 40, 20)[1].shape == (0, 21, 4)


def test_judge_sanity_rows_and_an_early_checkpoint(data_dir, tmp_path, monkeypatch, feature_cache, tiny_run):
    monkeypatch.setenv("MOGLOW_CACHE", str(feature_cache))
    run = tiny_run("moglow")  # three training steps: a model far from capture
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--runs", str(run), "--data", str(data_dir), "--split", "val", "--max-clips", "30",
                     "--samples", "1", "--naturalness", "--naturalness-train-clips", "60", "--temperature", "1.0",
                     "--no-foot-locking", "--out", str(out)]) == 0
    summary = json.loads((out / "naturalness" / "naturalness.json").read_text())
    rows = {name: row["auc"] for name, row in summary["rows"].items()}
    same = rows["real: half of the clips against the other half"]
    assert 0.3 <= same["all"]["auc"] <= 0.7 and same["all"]["low"] < 0.5 < same["all"]["high"], same
    assert rows["real + 1 cm noise"]["all"]["auc"] >= 0.95 and rows["real + 1 cm noise"]["dynamics"]["auc"] >= 0.95
    swing = rows["real, arm swing 0.8x"]
    assert swing["all"]["auc"] >= 0.8 and swing["pose"]["auc"] >= 0.75, swing
    assert swing["skeleton"]["auc"] <= 0.75, swing  # the bones keep their lengths: only the swing tells
    for name in ("moglow (moglow)", "moglow (moglow), delivered"):
        assert rows[name]["all"]["auc"] >= 0.95, (name, rows[name])
    ratios = summary["rows"]["moglow (moglow)"]["joint_ratios"]
    assert len(ratios) == 21 and set(ratios["Hand_L"]) == set(NF.MEASURES)
    report = (out / "naturalness" / "naturalness.md").read_text()
    assert "| real + 1 cm noise |" in report and (out / "naturalness" / "joint_ratios.png").stat().st_size > 1000
