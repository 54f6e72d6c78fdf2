"""Style: requests and mixtures, a run saved before the transformer and base settings, the judge, and the style
evaluation of a style-conditioned run (`evaluate --judge`) with `sample --style` mixtures."""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moglow_jax import cli
from moglow_jax.data.dataset import STYLES
from moglow_jax.evaluation.paths import SPEEDS
from moglow_jax.evaluation.style_eval import _styles_rollout, path_start_poses, style_walk_speeds
from moglow_jax.models import moglow as mg
from moglow_jax.runs import Run
from moglow_jax.runs.config import TrainConfig
from moglow_jax.synthesis import paths as P
from moglow_jax.synthesis.styles import blend, strengthen, style_strengths, style_vector

from .conftest import x64_context

FIXTURE = json.loads((Path(__file__).parent / "fixtures" / "style_run_before.json").read_text())


def test_style_requests_are_convex_combinations_of_the_one_hot_styles():
    np.testing.assert_array_equal(style_vector("elderly"), np.eye(7, dtype=np.float32)[STYLES.index("elderly")])
    np.testing.assert_array_equal(style_vector(None), np.eye(7, dtype=np.float32)[STYLES.index("normal")])
    mix = style_vector("elderly=3,youthful=1")
    np.testing.assert_allclose(mix[[STYLES.index("elderly"), STYLES.index("youthful")]], [0.75, 0.25], rtol=1e-6)
    assert mix.min() >= 0 and mix.sum() == pytest.approx(1.0)
    steps = blend("elderly", "youthful", 5)
    assert [t for t, _ in steps] == pytest.approx([0, 0.25, 0.5, 0.75, 1])
    for t, v in steps:
        np.testing.assert_allclose(v, (1 - t) * style_vector("elderly") + t * style_vector("youthful"), atol=1e-7)
    for bad, match in (("grumpy", "unknown style 'grumpy'"), ("elderly=-1", "finite number >= 0"),
                       ("elderly=0", "sum to 0"), ("elderly=x", "must be a number")):
        with pytest.raises(ValueError, match=match):
            style_vector(bad)


def test_a_style_strength_moves_the_request_away_from_the_even_mixture():
    """``strengthen(v, k) - u == k (v - u)`` with ``u = 1/7`` (1: the request unchanged), still summing to 1; strengths
    per style, and bad ones named."""
    even = np.full(7, 1 / 7)
    for request in ("elderly", "elderly=3,youthful=1"):
        v = style_vector(request)
        np.testing.assert_array_equal(strengthen(v, 1.0), v)  # the plain request, unchanged by construction
        for k in (0.5, 2.0, 6.0):
            s = strengthen(v, k)
            np.testing.assert_allclose(s - even, k * (v - even), atol=1e-6)
            assert s.sum() == pytest.approx(1.0, abs=1e-5)
    assert strengthen(style_vector("elderly"), 3.0).min() < 0  # past the one-hot vector: outside the training data
    assert style_strengths(None) == dict.fromkeys(STYLES, 1.0) and style_strengths("2") == dict.fromkeys(STYLES, 2.0)
    assert style_strengths("elderly=6,active=1.5") == {**dict.fromkeys(STYLES, 1.0), "elderly": 6.0, "active": 1.5}
    for bad, match in (("0", "finite number > 0"), ("elderly=-1", "finite number > 0"), ("grumpy=2", "unknown style"),
                       ("elderly=x", "must be a number"), ("inf", "finite number > 0")):
        with pytest.raises(ValueError, match=match):
            style_strengths(bad)


def test_a_style_run_saved_before_loads_and_computes_the_same():
    cfg = TrainConfig.from_dict(FIXTURE["config"])
    m = cfg.model
    assert cfg.condition_on_style and m.global_dim == 7 and (m.transformer, m.base) == ("affine", "normal")
    with x64_context():
        poses = jax.random.normal(jax.random.PRNGKey(0), (2, 20, m.pose_dim), jnp.float64)
        controls = jax.random.normal(jax.random.PRNGKey(1), (2, 20, m.control_dim), jnp.float64)
        g = jnp.asarray(np.eye(7)[[1, 6]], jnp.float64)

        @jax.jit
        def compute(poses, controls, g):
            params = mg.init(m, jax.random.PRNGKey(2), poses, controls, g, dtype=jnp.float64)
            x = mg.sample(m, params, jax.random.PRNGKey(3), controls, poses[:, : m.tau], 0.7, 20 - m.tau, g)
            return mg.nll(m, params, poses, controls, g), x

        nll, x = compute(poses, controls, g)
        np.testing.assert_allclose(float(nll), FIXTURE["nll"], rtol=1e-10)
        np.testing.assert_allclose(float(jnp.sum(jnp.abs(x))), FIXTURE["sample_abs_sum"], rtol=1e-9)
        np.testing.assert_allclose(float(jnp.sum(x)), FIXTURE["sample_sum"], rtol=1e-9, atol=1e-9)


QUICK = ["steps=3", "batch_size=4", "window_frames=10", "max_clips=14", "hidden=8", "flow_steps=2", "val_every=100",
         "val_windows=4", "checkpoint_every=100", "condition_on_style=true"]


def test_judge_and_the_style_evaluation_of_a_style_conditioned_run(data_dir, tmp_path, feature_cache, capsys):
    os.environ["MOGLOW_CACHE"] = str(feature_cache)
    try:
        judge = tmp_path / "judge"
        assert cli.main(["judge", "--out", str(judge), "--data", str(data_dir), "--steps", "150", "--max-clips", "84",
                         "--quiet"]) == 0
        report = json.loads((judge / "report.json").read_text())
        # Seven styles: chance is 1/7; the judge must beat it by a clear margin on held-out clips.
        assert report["val"]["accuracy"] > 0.5 and report["val"]["clips"] >= 14
        assert np.asarray(report["val"]["confusion"]).sum() == report["val"]["clips"]
        run = tmp_path / "styled"
        sets = [a for o in QUICK for a in ("--set", o)]
        assert cli.main(["train", "--preset", "tiny", "--data", str(data_dir), "--run", str(run), "--quiet", *sets]) == 0
        capsys.readouterr()
        out = tmp_path / "eval"
        base = ["evaluate", "--runs", str(run), "--data", str(data_dir), "--split", "val", "--max-clips", "7",
                "--samples", "1", "--no-foot-locking", "--out", str(out)]
        assert cli.main([*base[:-1], str(tmp_path / "no_judge"), "--max-clips", "2"]) == 0
        assert "style control not measured (give --judge" in capsys.readouterr().err
        assert cli.main(base + ["--judge", str(judge)]) == 0
        style = json.loads((out / "style" / "style.json").read_text())["rows"][0]
        assert set(style["per_style"]) == set(STYLES) and style["real"]["clips"] >= 1
        for r in style["per_style"].values():
            assert 0.0 <= r["sample_accuracy_paths"] <= 1.0
            assert 0.0 <= r["paths"]["stance_fraction"] <= 1.0 and np.isfinite(r["paths"]["jerk_ms3"])
        assert style["path_speeds"] == {name: SPEEDS["walk"] for name in STYLES}  # the constant itself, not computed
        # Each style's path samples start from a training walk of that style, as `sample --style` does; with
        # start="walk" every style starts from the run's one walk.
        saved = json.loads((run / "start.json").read_text())
        assert saved["styles"] and all(f"_{name}_" in one["clip"] for name, one in saved["styles"].items())
        assert style["path_start"].startswith("each style's own walk")
        cfg, params, normaliser = Run(run).load()
        controls = P.make_path("straight", 30, cfg.fps, 1.2, None, cfg.root_sigma_s, cfg.heading_sigma_s)[1]
        tau = cfg.model.tau
        for start in ("style", "walk"):
            _, first = path_start_poses(Run(run), cfg, start, data_dir)
            poses = _styles_rollout(cfg, params, 2, 1.0, 0, first)(normaliser, controls)
            assert poses.shape[0] == 2 * len(STYLES)
            for i, name in enumerate(STYLES):
                expected = Run(run).start(name if start == "style" else None)["pose_vectors"]
                joints = normaliser.joints_and_contacts(normaliser.poses(expected))[0]
                for k in (2 * i, 2 * i + 1):  # float32 normalisation round trip
                    np.testing.assert_allclose(poses[k, :tau], joints, atol=1e-5)
        # One path per style (path_speed="style") is the same computation as one path for all when the paths agree.
        shared = _styles_rollout(cfg, params, 2, 1.0, 0)(normaliser, controls)
        each = _styles_rollout(cfg, params, 2, 1.0, 0)(normaliser, np.stack([controls] * len(STYLES)))
        np.testing.assert_allclose(each, shared, atol=1e-6)
        # A strength for one style changes that style's samples only (same keys: the others are bit for bit the same).
        elderly = STYLES.index("elderly")
        strong = _styles_rollout(cfg, params, 2, 1.0, 0, style_strength={"elderly": 3.0})(normaliser, controls)
        rows = np.arange(len(shared)) // 2 == elderly
        np.testing.assert_array_equal(strong[~rows], shared[~rows])
        assert np.abs(strong[rows, tau:] - shared[rows, tau:]).max() > 1e-7  # the quick run reads its vector faintly
        assert "| elderly |" in (out / "style" / "style.md").read_text()
        assert cli.main(base + ["--judge", str(tmp_path / "nowhere")]) == 2
        assert "is not a style judge" in capsys.readouterr().err
        assert cli.main(base + ["--judge", str(judge), "--style-strength", "grumpy=2"]) == 2
        assert "unknown style 'grumpy'" in capsys.readouterr().err
        # A mixture of styles is a sampling request like any other.
        samples = tmp_path / "mix"
        assert cli.main(["sample", "--run", str(run), "--out", str(samples), "--frames", "30", "--render-frames", "0",
                         "--style", "elderly=0.5,youthful=0.5", "--no-foot-locking"]) == 0
        assert (samples / "samples.npz").exists()
        started = json.loads((samples / "summary.json").read_text())["start"]
        assert started.startswith(Run(run).start("elderly")["clip"])
        assert cli.main(["sample", "--run", str(run), "--out", str(samples), "--frames", "30", "--style", "grumpy"]) == 2
        assert cli.main(["sample", "--run", str(run), "--out", str(samples), "--frames", "30", "--style", "elderly",
                         "--style-strength", "0"]) == 2
        assert "style strength must be a finite number > 0" in capsys.readouterr().err
    finally:
        os.environ.pop("MOGLOW_CACHE", None)


def test_style_walk_speeds_are_each_styles_median_walking_speed():
    from types import SimpleNamespace

    def clip(style, content, metres_per_frame):
        t = np.arange(41, dtype=float)
        root = np.stack([0.6 * metres_per_frame * t, 0.8 * metres_per_frame * t, np.zeros_like(t)], axis=-1)
        return SimpleNamespace(style=style, content=content, features=SimpleNamespace(root=root))

    clips = [clip("elderly", "walk", 0.04), clip("elderly", "walk-turn-left", 0.05), clip("elderly", "walk", 0.03),
             clip("elderly", "run", 0.2), clip("active", "walk", 0.08)]
    speeds = style_walk_speeds(clips, fps=20.0)
    np.testing.assert_allclose([speeds["elderly"], speeds["active"]], [0.8, 1.6], rtol=1e-9)  # runs ignored
    assert speeds["normal"] == SPEEDS["walk"]  # no walks of that style: the walking path speed, the constant itself


@pytest.mark.parametrize("controls", [True, False])
def test_a_poses_only_judge_ignores_the_control_and_a_full_judge_reads_it(controls, tmp_path):
    from moglow_jax.evaluation.style_judge import JudgeConfig, JudgeNet, StyleJudge

    cfg = JudgeConfig(window=8, hidden=4, controls=controls)
    joints = ["Hips", "Foot_L"]
    width = 3 * len(joints) + (3 if controls else 0)
    params = JudgeNet(cfg.hidden).init(jax.random.PRNGKey(0), jnp.zeros((1, cfg.window, width), jnp.float32))
    judge = StyleJudge(cfg, params, np.zeros(width), np.ones(width), joints)
    judge.save(tmp_path)
    judge = StyleJudge.load(tmp_path)
    rng = np.random.default_rng(7)
    poses, controls_a = rng.normal(size=(20, 2, 3)), rng.normal(size=(20, 3))
    controls_b = controls_a + rng.normal(size=(20, 3))
    a, b = judge.probabilities(poses, controls_a)[0], judge.probabilities(poses, controls_b)[0]
    np.testing.assert_allclose(a.sum(), 1.0, rtol=1e-5)
    # The clip's probabilities are the mean of its 7 windows' (stride 2), judged unpadded one by one.
    from moglow_jax.evaluation.style_judge import _windows, frame_features

    w = _windows(frame_features(poses, controls_a, controls).astype(np.float32), 8, 2, cfg.control_columns)
    assert len(w) == 7
    np.testing.assert_allclose(judge.windows(poses, controls_a), w, rtol=1e-6, atol=1e-7)  # what the judge reads
    each = [jax.nn.softmax(JudgeNet(cfg.hidden).apply(params, w[i : i + 1])[0], -1)[0] for i in range(len(w))]
    np.testing.assert_allclose(a, np.mean(each, axis=0), rtol=1e-5, atol=1e-7)
    if controls:
        assert np.abs(a - b).max() > 1e-4
    else:
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="2 joints"):
        judge.probabilities(rng.normal(size=(20, 3, 3)), controls_a)
