"""The shipped pretrained model samples with no training, matches its own test-split table within the sampling
noise, and a damaged or unknown one is named."""

import json
import shutil
import warnings

import numpy as np
import pytest

from moglow_jax import cli
from moglow_jax.data.bvh import read_bvh
from moglow_jax.runs import pretrained


def test_pretrained_cpu_samples_a_walk_with_no_training(tmp_path):
    out = tmp_path / "walk"
    assert cli.main(["sample", "--run", "pretrained:cpu", "--out", str(out), "--path", "circle", "--frames", "60",
                     "--render-frames", "0", "--bvh"]) == 0
    z = np.load(out / "samples.npz")
    assert z["world_positions"].shape == (1, 70, 21, 3) and np.isfinite(z["world_positions"]).all()
    assert read_bvh(out / "sample_0.bvh").num_frames > 90  # 70 frames at 20 fps written at 30 fps
    assert json.loads((out / "summary.json").read_text())["bones"]["written"]["bone_dev_max_m"] < 1e-3


def test_pretrained_cpu_matches_its_table(data_dir, tmp_path):
    """Another seed than the table's three: each metric within four of their standard deviations (or a floor where
    three seeds happen to agree closely) of their mean."""
    from moglow_jax.evaluation.evaluate import evaluate_runs

    manifest = pretrained.verify(pretrained.resolve("pretrained:cpu"))
    table = manifest["table"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        got = evaluate_runs(["pretrained:cpu"], tmp_path, table["split"],
                            data_dir, samples=table["samples"], max_clips=table["clips"], seed=3,
                            temperature=table["temperature"])["summary"]["table"]["moglow (pretrained:cpu)"]
    floors = {"nll_nats_per_dim": 1e-3, "stance_fraction": 0.01, "skate_fraction": 0.015, "jerk_ms3": 5.0,
              "skate_fraction_locked": 0.015, "diversity_m": 0.002}
    for key, row in table["metrics"].items():
        assert abs(got[key] - row["mean"]) <= max(4 * row["std"], floors[key]), (key, got[key], row)


def test_a_damaged_or_unknown_pretrained_model_is_named(tmp_path, monkeypatch, capsys):
    copy = tmp_path / "cpu"
    shutil.copytree(pretrained.resolve("pretrained:cpu"), copy)
    data = bytearray((copy / "params.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / "params.npz").write_bytes(bytes(data))
    monkeypatch.setattr(pretrained, "HERE", tmp_path)
    with pytest.raises(pretrained.PretrainedError, match=r"params.npz: damaged \(its SHA-256 does not match"):
        from moglow_jax.runs.run_dir import Run

        Run("pretrained:cpu").load()
    capsys.readouterr()
    assert cli.main(["sample", "--run", "pretrained:nope", "--out", str(tmp_path / "x")]) == 2
    assert "pretrained:nope: no such pretrained model; shipped: cpu" in capsys.readouterr().err
