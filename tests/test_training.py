"""Training: exact resume, data-parallel sharding, multi-process, non-finite stop, configuration, CLI."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from moglow_jax import cli
from moglow_jax.runs import Run, RunError, build_config, load_params, resume_config
from moglow_jax.runs.config import TrainConfig
from moglow_jax.training import trainer
from moglow_jax.training.optim import noam_schedule
from moglow_jax.training.steps import make_train_step

from .helpers import child_xla_flags

QUICK = ["steps=6", "batch_size=8", "window_frames=10", "max_clips=8", "hidden=8", "flow_steps=2", "val_every=3",
         "val_windows=8", "checkpoint_every=2", "log_every=1", "warmup=3"]
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def cache(feature_cache):
    path = feature_cache
    os.environ["MOGLOW_CACHE"] = str(path)
    yield path
    os.environ.pop("MOGLOW_CACHE", None)


def leaves(state):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(state["params"]))]


def test_resumed_run_equals_uninterrupted(data_dir, cache, tmp_path):
    cfg = build_config("tiny", QUICK)
    full = trainer.train(cfg, tmp_path / "full", data_dir, progress=False)
    part = trainer.train(cfg, tmp_path / "part", data_dir, progress=False, stop_after=3)
    assert part["status"] == "interrupted" and part["step"] == 3
    shutil.copytree(tmp_path / "part", tmp_path / "at3")  # the run as it stood at step 3
    with pytest.raises(trainer.TrainingError, match="--resume"):
        trainer.train(cfg, tmp_path / "part", data_dir, progress=False)
    rest = trainer.train(cfg, tmp_path / "part", data_dir, progress=False, resume=True)
    # RUN@STEP reads a kept checkpoint: the parameters the run had then, and the metrics logged up to it.
    pinned, then, latest = (load_params(p)[1] for p in (f"{tmp_path / 'part'}@3", tmp_path / "at3", tmp_path / "part"))
    for a, b in zip(jax.tree_util.tree_leaves(pinned), jax.tree_util.tree_leaves(then)):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(pinned), jax.tree_util.tree_leaves(latest)))
    assert max(r["step"] for r in Run(f"{tmp_path / 'part'}@3").metrics()) == 3
    with pytest.raises(RunError, match=r"no checkpoint at step 5 .*kept: "):
        load_params(f"{tmp_path / 'part'}@5")
    with pytest.raises(trainer.TrainingError, match="read-only"):
        trainer.train(cfg, f"{tmp_path / 'part'}@3", data_dir, progress=False, resume=True)
    assert rest["step"] == full["step"] == 6
    for a, b in zip(leaves(full["state"]), leaves(rest["state"])):
        np.testing.assert_array_equal(a, b)
    assert rest["loss"] == full["loss"]
    # A finished 3-step run trained on to 6 on --resume (steps=6) equals the 6-step run, and records its new length.
    short = trainer.train(build_config("tiny", QUICK + ["steps=3"]), tmp_path / "short", data_dir, progress=False)
    assert short["status"] == "finished" and short["step"] == 3
    with pytest.raises(trainer.TrainingError, match="differs from .* in more than steps"):
        trainer.train(build_config("tiny", QUICK + ["seed=1"]), tmp_path / "short", data_dir, progress=False,
                      resume=True)
    longer = resume_config(Run(tmp_path / "short").config(), ["steps=6"])
    on = trainer.train(longer, tmp_path / "short", data_dir, progress=False, resume=True)
    assert on["step"] == 6 and Run(tmp_path / "short").config().steps == 6
    for a, b in zip(leaves(full["state"]), leaves(on["state"])):
        np.testing.assert_array_equal(a, b)
    # Metrics, curves and the last k checkpoints are there.
    rows = [json.loads(l) for l in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3, 4, 5, 6]
    assert any("val_nll" in r for r in rows)
    assert (tmp_path / "full" / "curves.png").stat().st_size > 1000
    kept = sorted(int(p.name) for p in (tmp_path / "full" / "checkpoints").iterdir() if p.name.isdigit())
    assert kept == [2, 4, 6]  # keep_checkpoints=3 of the tiny preset (step 0 rotated out)


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(data_dir, cache, tmp_path):
    cfg = build_config("tiny", QUICK + ["peak_lr=1e30", "clip_value=0", "clip_norm=0", "warmup=1"])
    with pytest.raises(trainer.TrainingError, match="non-finite"):
        trainer.train(cfg, tmp_path / "boom", data_dir, progress=False)
    cfg_params, params, _ = load_params(tmp_path / "boom")
    assert all(np.all(np.isfinite(np.asarray(p))) for p in jax.tree_util.tree_leaves(params))


def test_configuration_overrides_and_errors():
    cfg = build_config("tiny", ["hidden=12", "model.flow_steps=3", "steps=7", "mirror=false"])
    assert (cfg.model.hidden, cfg.model.flow_steps, cfg.steps, cfg.mirror) == (12, 3, 7, False)
    with pytest.raises(ValueError, match="unknown setting 'hiden'"):
        build_config("tiny", ["hiden=3"])
    with pytest.raises(ValueError, match="key=value"):
        build_config("tiny", ["hidden"])
    with pytest.raises(ValueError, match="unknown preset"):
        build_config("huge")
    with pytest.raises(ValueError, match="constant_features must be 'jitter' or 'drop'"):
        build_config("tiny", ["constant_features=remove"])
    with pytest.raises(ValueError, match="min_window_frames must be between 0 .* and window_frames=30, got 31"):
        build_config("tiny", ["min_window_frames=31"])
    with pytest.raises(ValueError, match="min_window_frames=5 pads windows past a clip's end, which 'lstm_mse' cannot"):
        build_config("tiny", ["min_window_frames=5"], model_type="lstm_mse")
    with pytest.raises(ValueError, match="clip_end_frames=3: 'lstm_gauss' cannot leave frames out of its loss"):
        build_config("tiny", ["clip_end_frames=3"], model_type="lstm_gauss")
    with pytest.raises(ValueError, match="clip_end_frames must be >= 0, got -1"):
        build_config("tiny", ["clip_end_frames=-1"])
    old = TrainConfig.from_dict({k: v for k, v in build_config("tiny").to_dict().items()
                                 if k not in ("min_window_frames", "clip_end_frames")})  # a run saved before them
    assert (old.min_window_frames, old.clip_end_frames) == (0, 0)
    # On --resume only the run's length and reporting can change; a model or data setting is refused by name.
    saved = build_config("tiny", ["steps=7"])
    assert resume_config(saved, ["steps=20", "val_every=5"]) == build_config("tiny", ["steps=20", "val_every=5"])
    assert resume_config(saved, ["hidden=16", "mirror=true"]) == saved  # the saved values, repeated
    with pytest.raises(ValueError, match=r"--set hidden=4: a resumed run keeps the settings it was trained with \(hidden=16\)"):
        resume_config(saved, ["hidden=4"])
    with pytest.raises(ValueError, match=r"--set seed=3: a resumed run keeps the settings it was trained with \(seed=0\)"):
        resume_config(saved, ["seed=3"])
    with pytest.raises(ValueError, match="unknown setting 'hiden'"):
        resume_config(saved, ["hiden=4"])
    with pytest.raises(ValueError, match="--set steps=0: must be >= 1"):
        resume_config(saved, ["steps=0"])
    with pytest.raises(ValueError, match="--set steps=many: expected int"):
        resume_config(saved, ["steps=many"])
    paper = build_config("paper")
    assert (paper.batch_size, paper.steps, paper.peak_lr, paper.warmup, paper.floor_lr, paper.clip_value, paper.clip_norm) == (
        100, 80_000, 1e-3, 1000, 1e-4, 5.0, 100.0)
    assert paper.model.hidden == 512 and paper.model.flow_steps == 16


def test_noam_schedule_shape():
    s = noam_schedule(1e-3, 100, 1e-4)
    lr = np.array([float(s(i)) for i in range(0, 100000, 50)])
    peak = int(np.argmax(lr)) * 50
    assert 90 <= peak <= 110 and abs(lr.max() - 1e-3) < 2e-5
    assert np.all(np.diff(lr[: peak // 50]) > 0) and np.all(np.diff(lr[peak // 50 + 1 :]) <= 1e-12)
    assert abs(lr[-1] - 1e-4) < 1e-9  # the floor


def _worker(args, env_extra, timeout=600):
    env = dict(os.environ, **env_extra)
    env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "tests.train_worker", *args], env=env, cwd=HERE.parent,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finish(proc, timeout=600):
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out[-3000:]


def _compare(a, b, rtol):
    za, zb = np.load(a), np.load(b)
    np.testing.assert_allclose(za["loss"], zb["loss"], rtol=rtol)
    keys = [k for k in za.files if k.startswith("arr_")]
    assert keys and keys == [k for k in zb.files if k.startswith("arr_")]
    for k in keys:
        np.testing.assert_allclose(za[k], zb[k], rtol=rtol, atol=rtol)


@pytest.fixture(scope="module")
def single_device_run(data_dir, cache, tmp_path_factory):
    """The QUICK run on one device in its own process: the reference of both parallel tests (trained once)."""
    path = tmp_path_factory.mktemp("single")
    _finish(_worker([str(path / "run"), str(path / "one.npz"), str(data_dir), *QUICK], {"XLA_FLAGS": child_xla_flags()}))
    return path / "one.npz"


def test_data_parallel_over_four_devices_equals_single_device(data_dir, cache, tmp_path, single_device_run):
    multi = _worker([str(tmp_path / "r4"), str(tmp_path / "four.npz"), str(data_dir), *QUICK],
                    {"XLA_FLAGS": child_xla_flags(), "MOGLOW_TEST_CPU_DEVICES": "4"})  # trainer.split_cpu_into_devices(4)
    _finish(multi)
    assert int(np.load(tmp_path / "four.npz")["devices"]) == 4
    _compare(single_device_run, tmp_path / "four.npz", 2e-4)


def test_data_parallel_with_padded_windows_equals_single_device(data_dir, cache, tmp_path):
    """Windows padded past their clips' ends (min_window_frames) leave different numbers of real frames on each
    device; the step weighs the devices by them, so four devices still take one device's step."""
    padded = [*QUICK, "window_frames=30", "min_window_frames=1"]
    one = _worker([str(tmp_path / "r1"), str(tmp_path / "one.npz"), str(data_dir), *padded],
                  {"XLA_FLAGS": child_xla_flags()})
    _finish(one)
    four = _worker([str(tmp_path / "r4"), str(tmp_path / "four.npz"), str(data_dir), *padded],
                   {"XLA_FLAGS": child_xla_flags(), "MOGLOW_TEST_CPU_DEVICES": "4"})
    _finish(four)
    _compare(tmp_path / "one.npz", tmp_path / "four.npz", 2e-4)


def test_cpu_device_count_choice_and_errors():
    import jax

    from moglow_jax.training.devices import DeviceError, cpu_devices_for, split_cpu_into_devices

    cores = len(os.sched_getaffinity(0))
    auto = cpu_devices_for(32)  # a divisor of the batch, at most one device per core, every core if it can
    assert 32 % auto == 0 and auto <= cores and (auto == cores or 32 % cores or cores > 32)
    assert cpu_devices_for(7) in (1, 7) and 7 % cpu_devices_for(7) == 0
    assert cpu_devices_for(32, "4") == 4 and cpu_devices_for(32, 1) == 1
    assert cpu_devices_for(32, "4", processes=2) == 4
    assert cpu_devices_for(100, hidden=512) == 1 and cpu_devices_for(100, "2", hidden=512) == 2  # paper: one device
    assert cpu_devices_for(32, hidden=128) == cpu_devices_for(32)
    with pytest.raises(DeviceError, match="divide the per-process batch of 16"):
        cpu_devices_for(32, 3, processes=2)
    with pytest.raises(DeviceError, match="whole number or 'auto'"):
        cpu_devices_for(32, "two")
    jax.devices()  # backends are up in this process: too late to split, and it says so
    assert split_cpu_into_devices(2) == 0 and split_cpu_into_devices(1) == 1


def test_two_processes_on_localhost_equal_one(data_dir, cache, tmp_path, single_device_run):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    procs = [
        _worker([str(tmp_path / "m"), str(tmp_path / "two.npz"), str(data_dir), *QUICK],
                {"XLA_FLAGS": child_xla_flags(), "JAX_PLATFORMS": "cpu", "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
                 "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": str(i)})
        for i in range(2)
    ]
    for p in procs:
        _finish(p)
    assert int(np.load(tmp_path / "two.npz")["devices"]) == 2
    _compare(single_device_run, tmp_path / "two.npz", 2e-4)


def test_cli_train_then_sample(data_dir, cache, tmp_path, capsys):
    run = tmp_path / "run"
    # In the previous features (the hips' own projection as the root, no contacts) the model sees the 61 varying
    # pose features; the sampler restores the two constants (the hips' local x, z).
    previous = ["root_sigma_s=0", "heading_sigma_s=0.125", "foot_contacts=false"]
    sets = [arg for o in [*QUICK, *previous, "constant_features=drop"] for arg in ("--set", o)]
    capsys.readouterr()
    assert cli.main(["train", "--preset", "tiny", "--data", str(data_dir), "--run", str(run), "--quiet", *sets]) == 2
    assert "--set pose_dim=61" in capsys.readouterr().err
    rc = cli.main(["train", "--preset", "tiny", "--data", str(data_dir), "--run", str(run), "--quiet", *sets,
                   "--set", "pose_dim=61"])
    assert rc == 0
    saved = json.loads((run / "config.json").read_text())
    assert saved["model"]["hidden"] == 8 and saved["steps"] == 6 and saved["model"]["pose_dim"] == 61
    out = tmp_path / "sample"
    # Every sample below has 20 frames, so the calls of one batch size reuse one compiled rollout.
    rc = cli.main(["sample", "--run", str(run), "--out", str(out), "--path", "circle", "--frames", "20", "--render-frames",
                   "10", "--samples", "2"])
    assert rc == 0
    z = np.load(out / "samples.npz")
    assert z["world_positions"].shape == (2, 20 + 10, 21, 3)
    # The root follows the requested path: the hips' ground track matches the path's root.
    np.testing.assert_allclose(z["world_positions"][0, :, 0, [0, 2]].T, z["root"][:, :2], atol=1e-9)
    from PIL import Image

    with Image.open(out / "sample.gif") as gif:
        assert gif.n_frames == 5  # --render-frames 10 at 20 fps, shown at 10 frames per second
    assert list(z["joints"][:2]) == ["Hips", "Spine"]  # joint names from the run's skeleton, not a copy
    # The first tau = 10 frames are the run's saved start: frames of a real training walk, as the capture has them.
    start = json.loads((run / "start.json").read_text())
    from moglow_jax.data import dataset as D

    assert "_walk_" in start["clip"]
    clip = D.load_clips([f for f in D.split_files(data_dir, "train") if f.name == start["clip"]], Run(run).config().features)[0]
    frames = slice(start["first_frame"], start["first_frame"] + 10)
    np.testing.assert_allclose(start["pose_vectors"], clip.features.pose_vectors()[frames], atol=1e-9)
    np.testing.assert_allclose(z["local_poses_raw"][:, :10], np.broadcast_to(clip.features.poses[frames], (2, 10, 21, 3)),
                               atol=1e-5)
    # What is written out is on the rig's bone lengths (the BVH files' own); the model's output is kept beside it.
    from moglow_jax.data.bones import bone_lengths

    parents = Run(run).skeleton()[1]
    rig_lengths = Run(run).bone_lengths()
    for key in ("world_positions", "local_poses"):
        np.testing.assert_allclose(bone_lengths(z[key], parents)[..., 1:], np.broadcast_to(rig_lengths[1:], (2, 30, 20)),
                                   atol=1e-9)
    assert np.abs(bone_lengths(z["world_positions_raw"], parents)[..., 1:] - rig_lengths[1:]).max() > 1e-3
    np.testing.assert_allclose(z["world_positions"][:, :, 0], z["world_positions_raw"][:, :, 0], atol=1e-12)  # the hips
    assert start["clip"] in json.loads((out / "summary.json").read_text())["start"]
    # --start mean: ten copies of one pose (the mean); a run saved without start.json starts there and says so.
    assert cli.main(["sample", "--run", str(run), "--out", str(tmp_path / "m"), "--frames", "20", "--render-frames", "0",
                     "--start", "mean"]) == 0
    mean = np.load(tmp_path / "m" / "samples.npz")["local_poses"][0, :10]
    np.testing.assert_allclose(mean, np.broadcast_to(mean[:1], mean.shape), atol=1e-9)
    assert np.abs(mean - clip.features.poses[frames]).max() > 0.01
    (run / "start.json").rename(run / "start.saved")
    assert cli.main(["sample", "--run", str(run), "--out", str(tmp_path / "m"), "--frames", "20", "--render-frames", "0"]) == 0
    assert "no start.json" in json.loads((tmp_path / "m" / "summary.json").read_text())["start"]
    np.testing.assert_allclose(np.load(tmp_path / "m" / "samples.npz")["local_poses"][0, :10], mean, atol=1e-9)
    (run / "start.saved").rename(run / "start.json")
    assert cli.main(["sample", "--run", str(run), "--out", str(out), "--temperature", "-1"]) == 2
    # BVH out: one file per sample on the capture's rig at its 30 fps; `export` turns the npz into the same files.
    bvh_out = tmp_path / "bvh"
    assert cli.main(["sample", "--run", str(run), "--out", str(bvh_out), "--frames", "20", "--render-frames", "5",
                     "--samples", "2", "--bvh"]) == 0
    from moglow_jax.data.bvh import read_bvh

    files = sorted(bvh_out.glob("sample_*.bvh"))
    assert len(files) == 2 and abs(read_bvh(files[0]).fps - 30.0) < 1e-9
    summary = json.loads((bvh_out / "summary.json").read_text())
    # A 6-step model's bones are far from the rig's; the fit reports both figures, finite.
    assert all(np.isfinite([f["mean_error_m"], f["bone_length_mean_abs_diff_m"]]).all() for f in summary["bvh"]["fits"])
    assert cli.main(["export", "--npz", str(bvh_out / "samples.npz"), "--out", str(tmp_path / "exported")]) == 0
    first, again = read_bvh(files[0]), read_bvh(tmp_path / "exported" / "sample_0.bvh")
    np.testing.assert_allclose(again.motion, first.motion, atol=1e-6)
    # Foot locking is on by default: the npz keeps the raw samples beside the locked ones (this model has no
    # contacts, so they are found in the positions), and the BVH files are of the locked motion.
    z = np.load(bvh_out / "samples.npz")
    assert z["world_positions_locked"].shape == z["world_positions"].shape and "contacts" not in z
    assert summary["foot_locking"][0]["bone_stretch_max"] < 1e-6 and summary["foot_locking"][0]["root_shift_max_m"] <= 0.05 + 1e-9
    assert summary["bones"]["written"]["bone_dev_max_m"] <= 1e-3 < summary["bones"]["raw"]["bone_dev_max_m"]
    np.testing.assert_allclose(bone_lengths(z["world_positions_locked"], Run(run).skeleton()[1])[..., 1:],
                               np.broadcast_to(Run(run).bone_lengths()[1:], (2, 30, 20)), atol=1e-6)
    assert cli.main(["export", "--npz", str(bvh_out / "samples.npz"), "--out", str(tmp_path / "raw"), "--no-foot-locking"]) == 0
    from moglow_jax.data.features import resample
    from moglow_jax.synthesis.inverse_kinematics import pose_positions

    rig = Run(run).rig()
    err = lambda bvh, key: np.abs(pose_positions(rig, bvh) - resample(z[key][0], 20.0, 30.0)).mean()
    raw_bvh = read_bvh(tmp_path / "raw" / "sample_0.bvh")
    if not np.allclose(z["world_positions"], z["world_positions_locked"], atol=1e-6):
        assert err(raw_bvh, "world_positions") < err(raw_bvh, "world_positions_locked")
        assert err(first, "world_positions_locked") < err(first, "world_positions")
    # A run without a saved rig, and an npz without one, say what is missing.
    (run / "rig.json").unlink()
    capsys.readouterr()
    assert cli.main(["sample", "--run", str(run), "--out", str(bvh_out), "--frames", "20", "--bvh"]) == 2
    assert "no rig saved with this run" in capsys.readouterr().err
    assert cli.main(["export", "--npz", str(out / "samples.npz"), "--out", str(tmp_path / "e2")]) == 2
    assert "carries no rig" in capsys.readouterr().err
    assert cli.main(["train", "--preset", "tiny", "--run", str(tmp_path / "x"), "--set", "nonsense=1"]) == 2


def test_train_step_compiles_once():
    """New batches of the same shape reuse the compiled step (no recompilation between steps)."""
    import jax.numpy as jnp

    from moglow_jax.models import moglow
    from moglow_jax.training.optim import make_optimizer

    cfg = build_config("tiny", ["hidden=8", "flow_steps=2"])
    opt = make_optimizer(1e-3, 10, 1e-4, 5.0, 100.0)
    step = jax.jit(make_train_step(cfg, opt), donate_argnums=0)
    poses = jax.random.normal(jax.random.PRNGKey(0), (4, 20, cfg.model.pose_dim))
    controls = jax.random.normal(jax.random.PRNGKey(1), (4, 20, 3))
    params = moglow.init(cfg.model, jax.random.PRNGKey(2), poses, controls)
    state = {"params": params, "opt_state": opt.init(params), "step": jnp.zeros((), jnp.int32), "key": jax.random.PRNGKey(3)}
    for i in range(3):
        batch = {"poses": poses + i, "controls": controls * i}
        state, loss, ok = step(state, batch)
        assert bool(ok)
    assert step._cache_size() == 1
    assert int(state["step"]) == 3


def test_sigint_checkpoints_and_stops_cleanly(data_dir, cache, tmp_path):
    """An interrupted run saves its current step, exits cleanly, and resumes from there."""
    import signal
    import time

    run = tmp_path / "sig"
    overrides = [o for o in QUICK if not o.startswith(("steps=", "checkpoint_every="))] + ["steps=100000",
                                                                                           "checkpoint_every=100000"]
    cmd = [sys.executable, "-m", "moglow_jax.cli", "train", "--preset", "tiny", "--data", str(data_dir), "--run", str(run),
           "--quiet"]
    cmd += sum((["--set", o] for o in overrides), [])
    env = dict(os.environ, PYTHONPATH=str(HERE.parent / "src"))
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = run / "metrics.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and (not metrics.exists() or len(metrics.read_text().splitlines()) < 3):
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert result["status"] == "interrupted" and 3 <= result["step"] < 100000
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    assert steps[-1] == result["step"]
