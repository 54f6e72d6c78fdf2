"""Run directories and run configuration: what is saved is what is read, and bad input gets a named error."""

import json

import numpy as np
import pytest

from moglow_jax import cli
from moglow_jax.data import dataset as D
from moglow_jax.data.features import parent_indices
from moglow_jax.data.rig import capture_rig
from moglow_jax.runs import Run, RunError, TrainConfig, build_config

JOINTS = ["Hips", "Spine", "Head", "Leg"]
PARENTS = [-1, 0, 1, 0]


def _normaliser(d=12, c=3):
    rng = np.random.default_rng(0)
    return D.Normaliser(rng.normal(size=d), rng.uniform(1, 2, d), rng.normal(size=c), rng.uniform(1, 2, c),
                        np.arange(d) < 2)


def test_a_run_reads_back_what_it_saved(tmp_path):
    cfg = build_config("tiny", ["hidden=12", "flow_steps=3", "steps=7"])
    norm = _normaliser()
    run = Run(tmp_path / "r")
    run.create(cfg, norm, JOINTS, PARENTS)
    assert run.exists() and not run.has_checkpoints()
    assert run.config().to_dict() == cfg.to_dict()
    back = run.normaliser()
    for f in ("pose_mean", "pose_std", "control_mean", "control_std", "constant"):
        np.testing.assert_array_equal(getattr(back, f), getattr(norm, f))
    assert run.skeleton() == (JOINTS, PARENTS)
    run.append_metrics({"step": 1, "loss": 0.5})
    run.append_metrics({"step": 2, "val_nll": 0.25})
    assert run.metrics() == [{"step": 1, "loss": 0.5}, {"step": 2, "val_nll": 0.25}]
    assert not list(run.path.glob("*.tmp"))  # atomic writes leave no temporaries


def test_missing_and_damaged_files_are_named(tmp_path):
    run = Run(tmp_path / "r")
    with pytest.raises(RunError, match=r"is not a run directory \(no config.json\)"):
        run.load()
    run.create(build_config("tiny"), _normaliser(), JOINTS, PARENTS)
    (run.path / "normaliser.json").write_text("{not json")
    with pytest.raises(RunError, match=r"normaliser.json: not valid JSON"):
        run.normaliser()
    (run.path / "skeleton.json").unlink()
    with pytest.raises(RunError, match=r"skeleton.json: missing"):
        run.skeleton()
    run.create(build_config("tiny"), _normaliser(), JOINTS, PARENTS)
    with pytest.raises(RunError, match="no checkpoint in"):
        run.load()


def test_configs_saved_with_the_old_flow_step_name_still_load(tmp_path):
    d = build_config("tiny", ["flow_steps=3"]).to_dict()
    d["model"]["num_steps"] = d["model"].pop("flow_steps")
    cfg = TrainConfig.from_dict(json.loads(json.dumps(d)))
    assert cfg.model.flow_steps == 3


def test_training_steps_and_flow_steps_cannot_be_confused():
    cfg = build_config("tiny", ["steps=11", "flow_steps=3"])
    assert (cfg.steps, cfg.model.flow_steps) == (11, 3)
    for bad in ("num_steps=3", "model.num_steps=3"):
        with pytest.raises(ValueError, match=r"steps=N for training steps .* flow_steps=K for the model's flow steps"):
            build_config("tiny", [bad])


def test_bad_set_values_name_the_setting():
    with pytest.raises(ValueError, match=r"--set hidden=abc: expected int"):
        build_config("tiny", ["hidden=abc"])
    with pytest.raises(ValueError, match=r"--set mirror=maybe: expected bool"):
        build_config("tiny", ["mirror=maybe"])
    with pytest.raises(ValueError, match="MoGlowConfig.dropout must be in"):
        build_config("tiny", ["dropout=1.5"])
    with pytest.raises(ValueError, match="BaselineConfig.history_dropout must be in"):
        build_config("tiny", ["model_type=lstm_gauss", "history_dropout=-0.1"])
    with pytest.raises(ValueError, match="unknown setting 'hiden'"):
        build_config("tiny", ["hiden=3"])


def test_cli_reports_a_missing_run_by_name(tmp_path, capsys):
    assert cli.main(["sample", "--run", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "is not a run directory" in capsys.readouterr().err


def test_saved_skeleton_is_the_captures(data_dir):
    """A run's skeleton (joint names and parents) comes from the capture's rig and matches the features' joints."""
    rig = capture_rig(D.split_files(data_dir, "train")[0])
    assert rig.pose_parents() == parent_indices(rig.pose_joints)
    assert rig.pose_joints[0] == "Hips" and len(rig.pose_joints) == 21


def test_a_configuration_saved_before_moglows_control_loads_with_its_own_features():
    """Configurations written before the root was smoothed and the contacts added named the heading's smoothing
    by twice its standard deviation and had no contacts: they load with the features they were trained on."""
    old = build_config("tiny").to_dict()
    for key in ("heading_sigma_s", "root_sigma_s", "foot_contacts", "root_ends"):
        del old[key]
    old.update(heading_smoothing_s=0.25, root_smoothing_s=0.0)
    assert TrainConfig.from_dict(old).features == D.LEGACY_FEATURES
    old["root_smoothing_s"] = 0.4
    cfg = TrainConfig.from_dict(old)
    assert (cfg.root_sigma_s, cfg.heading_sigma_s, cfg.foot_contacts) == (0.2, 0.125, False)
    assert TrainConfig.from_dict(build_config("tiny").to_dict()).features == D.FeatureSettings()


def test_normaliser_frames_is_checked_and_runs_saved_before_it_fit_on_every_frame():
    old = build_config("tiny", ["normaliser_frames=counted"]).to_dict()
    assert TrainConfig.from_dict(old).normaliser_frames == "counted"
    del old["normaliser_frames"]
    assert TrainConfig.from_dict(old).normaliser_frames == "all"
    with pytest.raises(ValueError, match="normaliser_frames must be 'all' or 'counted', got 'ends'"):
        build_config("tiny", ["normaliser_frames=ends"])


def test_a_configuration_saved_before_the_reflected_root_ends_loads_with_truncated_ends():
    old = build_config("tiny", ["root_ends=reflect"]).to_dict()
    assert TrainConfig.from_dict(old).root_ends == "reflect"
    del old["root_ends"]
    assert TrainConfig.from_dict(old).features.root_ends == "truncate"
    with pytest.raises(ValueError, match="root_ends: expected one of reflect, truncate, got 'cut'"):
        build_config("tiny", ["root_ends=cut"])


def test_feature_settings_and_the_pose_dim_that_follows_them():
    assert build_config("cpu").model.pose_dim == 67 and build_config("cpu", ["foot_contacts=false"]).model.pose_dim == 63
    assert build_config("cpu", ["pose_dim=61", "foot_contacts=false"]).model.pose_dim == 61
    with pytest.raises(ValueError, match="root_sigma_s=S, the Gaussian's standard deviation in seconds"):
        build_config("cpu", ["root_smoothing_s=0.4"])


def test_held_out_styles_are_checked_and_left_out_of_the_files(tmp_path):
    from pathlib import Path

    from moglow_jax.training.data import without_styles

    cfg = build_config("tiny", ["held_out_styles=elderly, youthful"])
    assert cfg.held_out == ("elderly", "youthful")
    with pytest.raises(ValueError, match="unknown style 'old'"):
        build_config("tiny", ["held_out_styles=old"])
    with pytest.raises(ValueError, match="at least one style"):
        build_config("tiny", ["held_out_styles=" + ",".join(D.STYLES)])
    files = [Path(f"ds2/dataset-2_walk_{s}_00{i}.bvh.gz") for i, s in enumerate(("elderly", "normal", "youthful"))]
    files.append(Path("ds2/notes.bvh"))  # another naming: kept
    assert [f.name for f in without_styles(files, cfg.held_out)] == ["dataset-2_walk_normal_001.bvh.gz", "notes.bvh"]
    assert TrainConfig.from_dict(cfg.to_dict()).held_out == cfg.held_out
