"""Motion metrics on motions with known answers, and the evaluate command end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from moglow_jax import cli
from moglow_jax.evaluation import metrics as M
from moglow_jax.evaluation.paths import start_clips


def test_foot_skating_detects_sliding_contacts():
    fps = 20.0
    f = 40
    world = np.zeros((f, 2, 3))
    world[:, :, 1] = 0.043  # planted toes
    world[:, 1, 0] = np.arange(f) * 0.5 / fps  # toe 1 slides at 0.5 m/s
    out = M.foot_skating(world, fps, [0, 1])
    assert out["contact_pairs"] == 2 * (f - 1)
    assert out["skate_fraction"] == pytest.approx(0.5)
    assert out["contact_speed_ms"] == pytest.approx(0.25)
    world[:, :, 1] = 0.2  # lifted: no contact at all
    assert M.foot_skating(world, fps, [0, 1])["contact_pairs"] == 0


def test_stance_fraction_counts_slow_toe_frames():
    fps = 20.0
    world = np.zeros((41, 2, 3))
    world[:, 0, 2] = np.arange(41) * 1.0 / fps  # toe 0 moves at 1 m/s throughout
    world[20:, 1, 2] = np.arange(21) * 0.1 / fps  # toe 1 stands for 20 frames, then creeps at 0.1 m/s: still slow
    assert M.stance_fraction(world, fps, [0, 1]) == pytest.approx(0.5)
    world[30:, 1, 2] += np.arange(11) * 0.5 / fps  # then 0.6 m/s for the last 10 frame pairs
    assert M.stance_fraction(world, fps, [0, 1]) == pytest.approx(30 / 80)


def test_jerk_of_a_cubic_is_six_times_its_coefficient():
    fps = 30.0
    t = np.arange(50) / fps
    world = np.zeros((50, 1, 3))
    world[:, 0, 0] = 2.0 * t**3
    assert M.jerk(world, fps) == pytest.approx(12.0, rel=1e-6)


def test_frechet_distance_and_diversity():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4000, 3))
    assert M.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-9)
    shifted = M.frechet_distance(a, a + np.array([1.0, 2.0, 0.0]))
    assert shifted == pytest.approx(5.0, rel=1e-6)
    scaled = M.frechet_distance(a, 2 * a)  # tr(C) + tr(4C) - 2 tr(2C) = tr(C) ~ 3
    assert scaled == pytest.approx(3.0, rel=0.1)
    # A diverged model's features (inf, NaN, or overflowing) give NaN, not a LAPACK error.
    for bad in (np.inf, np.nan):
        b = a.copy()
        b[7, 1] = bad
        assert np.isnan(M.frechet_distance(a, b))
    assert np.isnan(M.frechet_distance(a, a * 1e200))  # finite, but its covariance overflows
    assert np.isnan(M.frechet_distance(a, a[:1]))
    same = np.repeat(rng.normal(size=(1, 10, 2, 3)), 3, axis=0)
    assert M.diversity(same) < 1e-12
    assert M.diversity(same + rng.normal(size=same.shape)) > 0.5


def test_spread_of_real_clips_with_similar_controls():
    rng = np.random.default_rng(1)
    pose, ctrl, root = rng.normal(size=(128, 2, 3)), rng.normal(size=(128, 3)), np.zeros((128, 3))
    offset = np.array([0.3, 0.0, 0.4])  # the second clip: same controls, every joint moved by 0.5 m
    far = ctrl + 50.0  # a third clip whose controls are nowhere near
    identity = lambda poses, root: poses
    two = M.similar_control_spread([pose, pose + offset], [root, root], [ctrl, ctrl], identity, segment=32, group=2)
    # Two samples 0.5 m apart: each 0.25 m from their mean, times the sqrt(2 / 1) small-sample correction.
    np.testing.assert_allclose(two["spread_m"], 0.25 * np.sqrt(2), rtol=1e-12)
    assert two["control_distance"] == pytest.approx(0.0, abs=1e-6) and two["pieces"] == 8  # float rounding: ~1e-8
    # Neighbours are the nearest controls of *other* clips: the far clip is never a neighbour of the first two.
    three = M.similar_control_spread([pose, pose + offset, 100 + pose], [root] * 3, [ctrl, ctrl, far], identity, 32, 2)
    # Its own 4 pieces pair with one of theirs (173 m away: 122 m of spread); theirs still pair with each other (0.35 m).
    assert three["control_distance"] > 0
    assert 8 * 0.25 * np.sqrt(2) + 4 * 100 < 12 * three["spread_m"] < 8 * 0.25 * np.sqrt(2) + 4 * 150
    # One clip alone has no neighbours.
    assert np.isnan(M.similar_control_spread([pose], [root], [ctrl], identity, 32, 2)["spread_m"])




def test_evaluate_command_writes_a_report(data_dir, tmp_path, monkeypatch, capsys, feature_cache, tiny_run):
    monkeypatch.setenv("MOGLOW_CACHE", str(feature_cache))
    runs = [str(tiny_run("moglow")), str(tiny_run("lstm_mse"))]  # MoGlow: windows of tau + lookahead context
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--runs", *runs, "--data", str(data_dir), "--split", "val", "--max-clips", "2",
                     "--samples", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    table = summary["table"]
    assert set(table) == {"real data", "moglow (moglow)", "lstm_mse (lstm_mse)"}
    assert table["moglow (moglow)"]["nll_nats_per_dim"] is not None and table["lstm_mse (lstm_mse)"]["nll_nats_per_dim"] is None
    assert table["lstm_mse (lstm_mse)"]["diversity_m"] < 1e-9  # deterministic
    assert table["moglow (moglow)"]["diversity_m"] > 0.0
    assert 0.0 <= table["real data"]["skate_fraction"] < 0.2
    assert table["real data"]["diversity_m"] > 0.0  # real clips with similar controls differ
    assert "| real data |" in (out / "report.md").read_text()
    moglow_row = table["moglow (moglow)"]
    assert 0.3 < table["real data"]["stance_fraction"] < 0.8 and 0.0 <= moglow_row["stance_fraction"] <= 1.0
    assert moglow_row["root_shift_max_m"] <= 0.05 + 1e-9 and moglow_row["bone_stretch_max"] < 1e-6
    assert moglow_row["skate_fraction_locked"] <= moglow_row["skate_fraction"] + 0.05
    # A folder of the user's own files: a renamed joint stops the command with the file named, or is skipped.
    from dataclasses import replace

    from moglow_jax.data import dataset as D
    from moglow_jax.data.bvh import BVH, read_bvh, write_bvh

    folder = tmp_path / "mine"
    folder.mkdir()
    src = next(b for b in map(read_bvh, D.split_files(data_dir, "val")) if b.num_frames >= 150)
    write_bvh(BVH(src.joints, src.frame_time, src.motion[:150]), folder / "a_walk.bvh")
    renamed = [replace(j, name="Toe_L") if j.name == "Toes_L" else j for j in src.joints]
    write_bvh(BVH(renamed, src.frame_time, src.motion[:150]), folder / "b_other_rig.bvh")
    (folder / "a_walk.bvh.tmp").write_text("a temporary")
    write_bvh(BVH(src.joints, src.frame_time, src.motion[:31]), folder / "c_short.bvh")  # 20 frames at 20 fps
    base = ["evaluate", "--runs", runs[0], "--bvh-dir", str(folder), "--samples", "2", "--out", str(tmp_path / "e2")]
    capsys.readouterr()
    assert cli.main(base) == 2
    err = capsys.readouterr().err
    assert "b_other_rig.bvh: does not fit the model's skeleton: missing joints ['Toes_L']" in err
    with pytest.warns(UserWarning, match="left out c_short.bvh: 20 frames"):
        assert cli.main(base + ["--on-mismatch", "skip"]) == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "e2" / "metrics.json").read_text())
    assert summary["clips"] == 1 and [x["file"] for x in summary["left_out"]] == ["c_short.bvh"]
    assert "c_short.bvh" in (tmp_path / "e2" / "report.md").read_text()

    # Along paths: a built-in one and a CSV file, at both speeds, next to the real clips of the same content.
    csv = tmp_path / "turn.csv"
    csv.write_text("x,z\n0,0\n0,3\n3,3\n")
    assert cli.main(["evaluate", "--runs", runs[0], "--data", str(data_dir), "--split", "val", "--paths", "circle",
                     "--csv-paths", str(csv), "--path-frames", "40", "--rollout-frames", "60", "--samples", "2",
                     "--max-clips", "16", "--out", str(tmp_path / "paths")]) == 0
    paths = json.loads((tmp_path / "paths" / "paths.json").read_text())
    assert [(r["path"], r["content"]) for r in paths["rows"]] == [("circle", "walk"), ("turn.csv", "walk"),
                                                                   ("circle", "run"), ("turn.csv", "run")]
    assert 0.3 < paths["real"]["walk"]["stance_fraction"] < 0.8 and paths["real"]["run"]["clips"] > 0
    for row in paths["rows"]:
        assert row["frames"] == 40 and row["rollout_frames"] == 60 and 0.0 <= row["stance_fraction"] <= 1.0
        assert row["rollout_nonfinite_frames"] + row["rollout_frames_outside_5cm"] <= 60
        assert len(set(row["start_clips"])) == 2  # two samples, two different real clips to start from
    # The report gives the share of rollout frames outside as a percentage of the JSON's fraction.
    md_rows = [line for line in (tmp_path / "paths" / "paths.md").read_text().splitlines() if line.startswith("| moglow |")]
    assert len(md_rows) == 4
    for line, row in zip(md_rows, paths["rows"]):
        assert f"| {100 * row['rollout_fraction_outside_5cm']:.2f}% |" in line
    assert cli.main(["evaluate", "--runs", runs[1], "--paths", "spiral", "--out", str(tmp_path / "p2")]) == 2


@pytest.mark.parametrize("count", [1, 2, 3, 5, 8])
def test_path_starts_are_spread_over_the_split(count):
    """A split's clips are sorted by content and style: the starts must not all be its first clips (one style)."""
    pool = [f"clip_{i:02d}" for i in range(40)]
    chosen = start_clips(pool, count)
    assert len(chosen) == count and len(set(chosen)) == count
    positions = [pool.index(c) for c in chosen]
    assert positions[0] == 0 and (count == 1 or positions[-1] >= len(pool) * (count - 1) // count)
    assert sorted(start_clips(pool[:3], 6)) == sorted(pool[:3] * 2)  # more samples than clips: each clip as often as the others
