"""The training loop: data-parallel steps, checkpoints, exact resume, metrics and curves.

What a run saves, and where, is :mod:`moglow_jax.runs`. The data order is a pure function of ``(seed, step)``,
so ``resume`` continues exactly as an uninterrupted run would. Devices and multi-host start-up are
:mod:`.devices`; the step itself is :mod:`.steps`.
"""

from __future__ import annotations

import errno
import math
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from ..data import dataset as D
from ..data.rig import capture_rig
from ..evaluation.likelihood import evaluate_windows, make_eval
from ..runs.config import RESUMABLE_KEYS, TrainConfig
from ..runs.run_dir import Run
from .data import model_batch, prepare_data
from .optim import noam_schedule
from .progress import Progress, plot_curves
from .steps import compiled_training


class TrainingError(RuntimeError):
    pass


def _open_run(cfg: TrainConfig, run: Run, data_dir, resume: bool):
    """Check the run directory against ``resume`` and prepare the data (the saved normaliser and foot carry on
    resume); returns the configuration with its model's foot carry, the sampler and the validation windows."""
    normaliser = None
    if resume:
        saved = run.config()
        if cfg.foot_carry and getattr(saved.model, "carry", None) is not None:
            cfg = replace(cfg, model=replace(cfg.model, carry=saved.model.carry))
        if cfg.bone_carry and getattr(saved.model, "bone_carry", None) is not None:
            cfg = replace(cfg, model=replace(cfg.model, bone_carry=saved.model.bone_carry))
        if replace(saved, **{k: getattr(cfg, k) for k in RESUMABLE_KEYS}).to_dict() != cfg.to_dict():
            raise TrainingError(f"--resume: the configuration differs from {run.path / 'config.json'} in more than "
                                f"{', '.join(RESUMABLE_KEYS)}; resume with the saved one")
        normaliser = run.normaliser()
    elif run.has_checkpoints():
        raise TrainingError(f"{run.path} already holds checkpoints: pass --resume to continue, or choose a new --run")
    sampler, val_windows, normaliser, start, cfg = prepare_data(cfg, data_dir, normaliser)
    if jax.process_index() == 0:
        rig = capture_rig(D.split_files(data_dir, "train")[0])
        run.create(cfg, normaliser, rig.pose_joints, rig.pose_parents(), rig, start)
    return cfg, sampler, val_windows


class _Checkpointer:
    """Saves the replicated training state (one host copy) at most once per step."""

    def __init__(self, run: Run, keep: int):
        import orbax.checkpoint as ocp

        self.ocp, self.manager, self.run = ocp, run.checkpoint_manager(keep), run

    def latest(self):
        return self.manager.latest_step()

    def save(self, step: int, state) -> None:
        """Write a checkpoint (orbax writes it under a temporary name and renames it when complete, so an
        interrupted write never replaces a good checkpoint); a full disk stops training with a clear message."""
        if self.manager.latest_step() == step:
            return
        host = jax.tree_util.tree_map(lambda x: np.asarray(x.addressable_data(0)), state)
        try:
            self.manager.save(step, args=self.ocp.args.StandardSave(host), force=True)
            self.manager.wait_until_finished()
        except OSError as e:
            if e.errno in (errno.ENOSPC, errno.EDQUOT):
                raise TrainingError(f"no space left on the device while writing checkpoint {step} in "
                                    f"{self.run.checkpoint_dir}; the last complete checkpoint (step {self.latest()}) "
                                    f"is kept. Free some space and continue with --resume") from None
            raise


class _StopOnSignal:
    """SIGINT / SIGTERM ask the loop to stop after the current step (and checkpoint), inside a ``with``."""

    def __init__(self):
        self.signal, self._previous = None, {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[s] = signal.signal(s, self._on_signal)
            except ValueError:  # not the main thread
                pass
        return self

    def _on_signal(self, signum, frame):
        self.signal = signum

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def optimizer_lr(cfg: TrainConfig, step: int):
    """The learning rate used for step ``step`` (1-based)."""
    return noam_schedule(cfg.peak_lr, cfg.warmup, cfg.floor_lr)(step - 1)


def train(cfg: TrainConfig, run_dir, data_dir=None, resume: bool = False, progress: bool = True,
          stop_after: int | None = None) -> dict:
    """Train (or resume) a run; returns a summary. ``stop_after``: stop (and checkpoint) after this many
    steps of this call, as an interruption would."""
    run = Run(run_dir)
    if run.step is not None:
        raise TrainingError(f"{run_dir}: a run pinned at a step (@{run.step}) is read-only; train into the run "
                            f"directory itself ({run.path})")
    primary = jax.process_index() == 0
    cfg, sampler, val_windows = _open_run(cfg, run, data_dir, resume)
    devices = jax.devices()
    if cfg.batch_size % len(devices):
        raise TrainingError(f"batch_size {cfg.batch_size} must divide evenly over {len(devices)} devices")
    optimizer, step_fn, init_fn, replicated, data_sharding = compiled_training(cfg, devices)

    def global_batch(raw):
        return {k: jax.make_array_from_process_local_data(data_sharding, v) for k, v in model_batch(cfg, raw).items()}

    key = jax.random.PRNGKey(cfg.seed)
    init_batch = model_batch(cfg, sampler.batch(-1, whole=True))  # the same on every process
    params = init_fn(jax.random.fold_in(key, 1), init_batch)
    state = {"params": params, "opt_state": optimizer.init(params), "step": jnp.zeros((), jnp.int32), "key": key}
    state = jax.device_put(state, replicated)
    checkpoints = _Checkpointer(run, cfg.keep_checkpoints)
    if resume:
        state = jax.device_put(run.restore_state(state, checkpoints.manager), replicated)
    eval_fn = make_eval(cfg)
    log = run.append_metrics if primary else (lambda row: None)

    step = int(state["step"])
    if checkpoints.latest() is None:
        checkpoints.save(step, state)  # the initial state, so a run that fails at once still has a good checkpoint
    start_step, status, last_loss = step, "finished", float("nan")
    bar = Progress(cfg.steps, step, progress)
    clock = {"time": None, "step": step}
    # The next batch is gathered on a worker thread while the current step runs, so data never stalls a step.
    pool = ThreadPoolExecutor(max_workers=1)
    upcoming = pool.submit(sampler.batch, step)
    try:
        with _StopOnSignal() as stop:
            clock["time"] = time.time()
            while step < cfg.steps:
                raw = upcoming.result()
                upcoming = pool.submit(sampler.batch, step + 1)
                state, loss, finite = step_fn(state, global_batch(raw))
                if not bool(finite):
                    status = "non-finite"
                    raise TrainingError(
                        f"non-finite loss or gradient at step {step}; training stopped and the last good checkpoint "
                        f"(step {checkpoints.latest()}) is kept in {run.checkpoint_dir}. Lower peak_lr or clip_norm."
                    )
                step += 1
                last_loss = float(loss)
                if step % cfg.log_every == 0 or step == cfg.steps:
                    now = time.time()
                    rate = (step - clock["step"]) / max(now - clock["time"], 1e-9)
                    clock.update(time=now, step=step)
                    log({"step": step, "loss": last_loss, "lr": float(optimizer_lr(cfg, step)), "steps_per_s": rate,
                         "time": now})
                    bar.update(step, last_loss)
                if eval_fn is not None and (step % cfg.val_every == 0 or step == cfg.steps):
                    val = evaluate_windows(cfg, state["params"], val_windows, eval_fn=eval_fn)
                    log({"step": step, "val_nll": val, "val_bits_per_frame": val * cfg.model.pose_dim / math.log(2)})
                    if primary:
                        plot_curves(run)
                if step % cfg.checkpoint_every == 0:
                    checkpoints.save(step, state)
                if stop.signal is not None or (stop_after is not None and step - start_step >= stop_after):
                    status = "interrupted"
                    break
        checkpoints.save(step, state)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        bar.close()
    if primary and run.metrics_path.exists():
        plot_curves(run)
    return {"status": status, "step": step, "loss": last_loss, "run_dir": str(run.path), "state": state}
