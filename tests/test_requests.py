"""Requests a run cannot honour are named: refused with a clear error, or warned about and listed in the
summary where ignoring them is the documented behaviour."""

import json

import pytest

from moglow_jax import cli


@pytest.fixture(scope="module")
def runs(tiny_run):
    return {model: tiny_run(model) for model in ("moglow", "lstm_mse", "fixed")}


def _sample(run, out, *extra):
    return cli.main(["sample", "--run", str(run), "--out", str(out), "--frames", "20", "--render-frames", "0", *extra])


def test_style_requests_to_a_run_without_style_are_refused(runs, tmp_path, capsys):
    for option in (["--style", "elderly"], ["--style-strength", "2"]):
        capsys.readouterr()
        assert _sample(runs["moglow"], tmp_path / "s", *option) == 2
        err = capsys.readouterr().err
        assert f"{option[0]}: " in err and "trained without style conditioning" in err, err
    assert not (tmp_path / "s" / "samples.npz").exists()


def test_evaluate_style_strength_without_a_judge_is_refused(runs, tmp_path, capsys):
    assert cli.main(["evaluate", "--runs", str(runs["moglow"]), "--style-strength", "3", "--out", str(tmp_path)]) == 2
    assert "--style-strength applies to the style evaluation only" in capsys.readouterr().err


def test_a_temperature_for_the_deterministic_baseline_is_named(runs, tmp_path):
    with pytest.warns(UserWarning, match="ignored temperature 0.5: lstm_mse is deterministic"):
        assert _sample(runs["lstm_mse"], tmp_path / "t", "--temperature", "0.5") == 0
    ignored = json.loads((tmp_path / "t" / "summary.json").read_text())["ignored"]
    assert len(ignored) == 1 and ignored[0].startswith("temperature 0.5")
    assert _sample(runs["lstm_mse"], tmp_path / "u") == 0  # the default temperature: nothing to say
    assert json.loads((tmp_path / "u" / "summary.json").read_text())["ignored"] == []


def test_start_for_the_fixed_length_model_and_a_run_without_a_start_are_named(runs, tmp_path):
    with pytest.warns(UserWarning, match="ignored start mean: the fixed model samples its windows from the controls"):
        assert _sample(runs["fixed"], tmp_path / "f", "--start", "mean") == 0
    assert "start mean" in json.loads((tmp_path / "f" / "summary.json").read_text())["ignored"][0]
    run = runs["moglow"]
    (run / "start.json").rename(run / "start.saved")
    try:
        with pytest.warns(UserWarning, match="ignored start walk: .* has no start.json"):
            assert _sample(run, tmp_path / "w", "--start", "walk") == 0
        summary = json.loads((tmp_path / "w" / "summary.json").read_text())
        assert "the mean pose" in summary["start"] and "start walk" in summary["ignored"][0]
    finally:
        (run / "start.saved").rename(run / "start.json")
