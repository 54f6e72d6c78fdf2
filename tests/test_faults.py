"""Faults: a process killed while writing a checkpoint, a damaged latest checkpoint, a full disk. Nothing saved
is lost, and resuming continues exactly as an uninterrupted run would."""

from __future__ import annotations

import errno
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from moglow_jax.runs import Run, RunError, build_config
from moglow_jax.training import trainer

from .helpers import child_env

QUICK = ["steps=8", "batch_size=8", "window_frames=10", "max_clips=8", "hidden=8", "flow_steps=2", "val_every=100",
         "val_windows=8", "checkpoint_every=2", "log_every=1", "warmup=3", "keep_checkpoints=4"]
SRC = str(Path(__file__).resolve().parents[1] / "src")

# Trains, and at the checkpoint of step 6 starts orbax's write on a thread and kills the whole process with
# SIGKILL a moment later: the write is cut off wherever it has got to.
KILLED_DURING_WRITE = r"""
import os, signal, sys, threading, time
from moglow_jax.runs import build_config
from moglow_jax.training import trainer

original = trainer._Checkpointer.save
def save(self, step, state):
    if step == 6:
        threading.Thread(target=original, args=(self, step, state), daemon=True).start()
        time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGKILL)
    original(self, step, state)
trainer._Checkpointer.save = save
trainer.train(build_config("tiny", sys.argv[3:]), sys.argv[1], sys.argv[2], progress=False)
"""


def params_of(state):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(state["params"]))]


@pytest.fixture(scope="module")
def reference(data_dir, tmp_path_factory, feature_cache):
    """An uninterrupted run, and the cache its data went through."""
    cache = feature_cache
    mp = pytest.MonkeyPatch()
    mp.setenv("MOGLOW_CACHE", str(cache))
    out = trainer.train(build_config("tiny", QUICK), tmp_path_factory.mktemp("ref") / "run", data_dir, progress=False)
    yield out, cache
    mp.undo()


def test_kill_during_a_checkpoint_write_then_resume_exactly(data_dir, reference, tmp_path):
    ref, cache = reference
    run = tmp_path / "killed"
    env = child_env(PYTHONPATH=SRC, MOGLOW_CACHE=str(cache))
    proc = subprocess.run([sys.executable, "-c", KILLED_DURING_WRITE, str(run), str(data_dir), *QUICK], env=env,
                          capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr[-2000:]
    # Whatever the write had reached, the last complete checkpoint reads, and resuming ends where the
    # uninterrupted run ended, bit for bit.
    assert Run(run).load()[1] is not None
    rest = trainer.train(Run(run).config(), run, data_dir, progress=False, resume=True)
    assert rest["step"] == ref["step"] == 8
    for a, b in zip(params_of(rest["state"]), params_of(ref["state"])):
        np.testing.assert_array_equal(a, b)


def test_a_damaged_latest_checkpoint_is_named_and_the_previous_offered(data_dir, reference, tmp_path):
    ref, _ = reference
    run = Run(tmp_path / "damaged")
    shutil.copytree(Path(ref["run_dir"]), run.path)
    latest = max(int(p.name) for p in run.checkpoint_dir.iterdir() if p.name.isdigit())
    for f in (run.checkpoint_dir / str(latest)).rglob("*"):
        if f.is_file() and f.name not in ("_CHECKPOINT_METADATA", "commit_success.txt"):
            f.write_bytes(b"\0" * 7)  # every data file of the latest checkpoint overwritten
    with pytest.raises(RunError, match=rf"checkpoint {latest} in .* cannot be read .* the previous checkpoint is "
                                       rf"step {latest - 2}: move the damaged one aside"):
        run.load()
    (run.checkpoint_dir / str(latest)).rename(run.checkpoint_dir / f"{latest}.damaged")
    assert run.load()[1] is not None


def test_a_full_disk_stops_training_with_a_clear_message_and_loses_nothing(data_dir, reference, tmp_path,
                                                                            monkeypatch):
    ref, _ = reference
    original = ocp.CheckpointManager.save

    def save(self, step, *args, **kwargs):
        if step == 6:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, step, *args, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "save", save)
    run = tmp_path / "full_disk"
    with pytest.raises(trainer.TrainingError, match=r"no space left on the device while writing checkpoint 6 .* "
                                                    r"\(step 4\) is kept. Free some space and continue with --resume"):
        trainer.train(build_config("tiny", QUICK), run, data_dir, progress=False)
    monkeypatch.setattr(ocp.CheckpointManager, "save", original)
    rest = trainer.train(Run(run).config(), run, data_dir, progress=False, resume=True)
    for a, b in zip(params_of(rest["state"]), params_of(ref["state"])):
        np.testing.assert_array_equal(a, b)
