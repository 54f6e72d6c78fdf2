"""The training loop: sharded data-parallel steps, orbax checkpoints, exact resume, metrics and curves.

Run directory layout::

    run_dir/config.json        the full configuration (model and training)
    run_dir/normaliser.json    feature means and standard deviations (used by sampling and evaluation)
    run_dir/rig.json           the capture's BVH rig (hierarchy, channels, units), for BVH output
    run_dir/metrics.jsonl      one JSON object per logged step / validation
    run_dir/curves.png         training and validation curves
    run_dir/checkpoints/<step> orbax checkpoints (written atomically; the last ``keep_checkpoints`` kept)

A checkpoint holds the parameters, the optimiser state, the step and the random key; the data order is
a pure function of ``(seed, step)``, so ``resume`` continues exactly as an uninterrupted run would.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding, PartitionSpec as P

from ..data import dataset as D
from ..data.rig import RIG_FILE, capture_rig
from ..models import registry
from .config import TrainConfig
from .optim import make_optimizer


class TrainingError(RuntimeError):
    pass


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None) -> None:
    """Start JAX's multi-process runtime when a coordinator is configured (arguments, or the
    ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID`` environment variables)."""
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    if not coordinator:
        return
    num_processes = int(num_processes or os.environ["JAX_NUM_PROCESSES"])
    process_id = int(process_id if process_id is not None else os.environ["JAX_PROCESS_ID"])
    # CPU collectives across processes (harmless on accelerators); must not touch the backend before initialize.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


#: ``auto`` splits the CPU only while ``batch * hidden`` (per process) is at most this: the recurrences' per-frame
#: products are then too small to keep several cores busy. Measured on 2 cores (benchmarks/README.md): H 128,
#: batch 32 (4,096) trains 20% faster on 2 devices; `paper`, H 512, batch 100 (51,200) is no faster and needs
#: 1.2 GB more memory.
SPLIT_CPU_MAX_BATCH_HIDDEN = 16_384


def cpu_devices_for(batch_size: int, requested: int | str = "auto", processes: int = 1, hidden: int | None = None) -> int:
    """How many XLA CPU devices :func:`split_cpu_into_devices` makes: ``requested`` if an integer (it must
    divide the per-process batch), else (``"auto"``) 1 when ``batch * hidden`` exceeds
    ``SPLIT_CPU_MAX_BATCH_HIDDEN``, otherwise the largest divisor of the per-process batch that is at most this
    process's number of cores."""
    per_process = batch_size // max(processes, 1)
    if requested != "auto":
        try:
            n = int(requested)
        except (TypeError, ValueError):
            raise TrainingError(f"--cpu-devices must be a whole number or 'auto', got {requested!r}") from None
        if n < 1 or per_process % n:
            raise TrainingError(f"--cpu-devices {n} must be >= 1 and divide the per-process batch of {per_process}")
        return n
    if hidden is not None and per_process * hidden > SPLIT_CPU_MAX_BATCH_HIDDEN:
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(d for d in range(1, min(cores, per_process) + 1) if per_process % d == 0)


def split_cpu_into_devices(n: int) -> int:
    """Expose the host CPU as ``n`` XLA devices, so that data-parallel training (one batch slice per device,
    see :func:`make_train_step`) keeps every core busy in the recurrences: a time step's small matrix product
    runs on one core, so one device leaves the others idle there. Training a step of H 128, K 8, batch 32 on
    2 cores measured 20% faster with 2 devices (benchmarks/README.md; not the `paper` model, whose products
    already use both cores). Results are the same up to float rounding (the gradient is a mean of per-device
    means). Only the CPU platform is affected, and it must be called before JAX initialises its backends
    (before any JAX operation); returns the device count set, or 0 when it was too late (JAX keeps its
    current devices)."""
    if n <= 1:
        return 1
    try:  # JAX's own check; once the backends exist, a repeated update of the same value would not raise
        from jax._src.xla_bridge import backends_are_initialized

        if backends_are_initialized():
            return 0
    except ImportError:
        pass
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # backends already initialised: keep what is there
        return 0
    return n


# ------------------------------------------------------------------------------------------- data


def prepare_data(cfg: TrainConfig, data_dir=None, normaliser: D.Normaliser | None = None):
    """Training sampler (this process's shard), validation windows and the normaliser."""
    settings = D.FeatureSettings(cfg.fps, cfg.heading_smoothing_s, cfg.root_smoothing_s)
    train = D.load_split("train", data_dir, settings)
    val = D.load_split("val", data_dir, settings)
    if cfg.max_clips:
        # Every (content, style) cell keeps clips: take a strided subset, not the first files.
        train = train[:: max(1, len(train) // cfg.max_clips)][: cfg.max_clips]
        val = val[:: max(1, len(val) // max(1, cfg.max_clips // 4))]
    train = D.augment(train, cfg.mirror, cfg.reverse)
    normaliser = normaliser or D.Normaliser.fit(train)
    spec = registry.spec(cfg.model_type)
    multiple = spec.frame_multiple(cfg.model)
    if cfg.window_frames % multiple:
        raise ValueError(f"window_frames={cfg.window_frames} must be a multiple of {multiple} for {cfg.model_type}")
    window = cfg.window_frames + spec.context_frames(cfg.model)
    shard = (jax.process_index(), jax.process_count())
    sampler = D.WindowSampler.from_clips(train, normaliser, window, cfg.batch_size, cfg.seed, shard)
    val_windows = D.all_windows(val, normaliser, window)
    n = min(cfg.val_windows, len(val_windows["poses"]))
    val_windows = {k: v[:n] for k, v in val_windows.items()}
    return sampler, val_windows, normaliser


def _model_batch(cfg: TrainConfig, raw: dict) -> dict:
    batch = {"poses": raw["poses"], "controls": raw["controls"]}
    if cfg.condition_on_style:
        batch["global_cond"] = np.eye(len(D.STYLES), dtype=np.float32)[raw["style"]]
    return batch


# ------------------------------------------------------------------------------------------ steps


def data_parallel_step(cfg: TrainConfig, optimizer, devices):
    """The jitted :func:`make_train_step` over a one-axis mesh of ``devices``: state replicated, every batch
    split along its first axis, the state argument donated. Returns ``(step, replicated, data_sharding)``."""
    mesh = jax.sharding.Mesh(np.array(devices), ("data",))
    replicated, data_sharding = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
    step = jax.jit(make_train_step(cfg, optimizer, mesh), donate_argnums=0, out_shardings=(replicated, replicated, replicated))
    return step, replicated, data_sharding


def make_train_step(cfg: TrainConfig, optimizer, mesh=None):
    """``(state, batch) -> (state, loss, finite)``. With a mesh, each device computes the loss and gradient
    of its slice of the batch (``shard_map``) and one ``pmean`` combines them: collectives stay outside the
    time and flow-step loops. A step whose loss, gradient or new parameters are not finite is not applied."""
    spec = registry.spec(cfg.model_type)

    def local_loss_and_grad(params, batch, noise):
        loss, grads = jax.value_and_grad(lambda p: spec.loss(cfg.model, p, batch, noise))(params)
        if mesh is not None:
            loss, grads = jax.lax.pmean((loss, grads), "data")
        return loss, grads

    if mesh is not None:
        local_loss_and_grad = jax.shard_map(
            local_loss_and_grad, mesh=mesh, in_specs=(P(), P("data"), P("data")), out_specs=(P(), P()), check_vma=False
        )

    def train_step(state, batch):
        key = jax.random.fold_in(state["key"], state["step"])
        b, n = batch["poses"].shape[:2]
        noise = spec.noise(cfg.model, key, b, n)
        loss, grads = local_loss_and_grad(state["params"], batch, noise)
        updates, opt_state = optimizer.update(grads, state["opt_state"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        all_finite = lambda tree: jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(tree)]))
        finite = jnp.isfinite(loss) & all_finite(grads) & all_finite(params)
        keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, old)
        new_state = {
            "params": keep(params, state["params"]),
            "opt_state": keep(opt_state, state["opt_state"]),
            "step": state["step"] + finite.astype(state["step"].dtype),
            "key": state["key"],
        }
        return new_state, loss, finite

    return train_step


def make_eval(cfg: TrainConfig):
    spec = registry.spec(cfg.model_type)
    if spec.eval_nll is None:
        return None
    return jax.jit(lambda params, batch: spec.eval_nll(cfg.model, params, batch))


def evaluate_windows(cfg: TrainConfig, params, windows: dict, batch_size: int = 64, eval_fn=None) -> float:
    """Mean NLL (nats per dimension, dropout off) over windows, in equal-sized chunks (one compile)."""
    eval_fn = eval_fn or make_eval(cfg)
    n = len(windows["poses"])
    bs = min(batch_size, n)
    values = []
    for s in range(0, n - bs + 1, bs):
        chunk = {k: v[s : s + bs] for k, v in windows.items() if k in ("poses", "controls")}
        if cfg.condition_on_style and "style" in windows:
            chunk["global_cond"] = np.eye(len(D.STYLES), dtype=np.float32)[windows["style"][s : s + bs]]
        values.append(float(eval_fn(params, chunk)))
    return float(np.mean(values))


# ------------------------------------------------------------------------------------ checkpoints


def checkpoint_manager(run_dir: Path, keep: int):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False, create=True)
    return ocp.CheckpointManager((Path(run_dir) / "checkpoints").absolute(), options=options)


def restore_latest(run_dir: Path, state_like):
    import orbax.checkpoint as ocp

    mngr = checkpoint_manager(run_dir, 1000)
    step = mngr.latest_step()
    if step is None:
        raise TrainingError(f"no checkpoint to resume from in {Path(run_dir) / 'checkpoints'}")
    abstract = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), state_like)
    return mngr.restore(step, args=ocp.args.StandardRestore(abstract))


def load_params(run_dir) -> tuple[TrainConfig, dict, D.Normaliser]:
    """Configuration, parameters (of the latest checkpoint) and normaliser of a run, for sampling."""
    import orbax.checkpoint as ocp

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise TrainingError(f"{run_dir} is not a run directory (no config.json)")
    cfg = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    normaliser = D.Normaliser.from_dict(json.loads((run_dir / "normaliser.json").read_text()))
    mngr = checkpoint_manager(run_dir, 1000)
    step = mngr.latest_step()
    if step is None:
        raise TrainingError(f"no checkpoint in {run_dir / 'checkpoints'}")
    restored = mngr.restore(step, args=ocp.args.StandardRestore())
    return cfg, restored["params"], normaliser


# ------------------------------------------------------------------------------------------ loop


class _Progress:
    def __init__(self, total: int, start: int, enabled: bool):
        self.total, self.start, self.enabled = total, start, enabled and jax.process_index() == 0
        self.t0 = time.time()

    def update(self, step: int, loss: float):
        if not self.enabled:
            return
        done = step - self.start
        rate = done / max(time.time() - self.t0, 1e-9)
        left = (self.total - step) / rate if rate > 0 else float("inf")
        width = 30
        filled = int(width * step / max(self.total, 1))
        sys.stderr.write(
            f"\r[{'#' * filled}{'.' * (width - filled)}] step {step}/{self.total}  {rate:.2f} steps/s  "
            f"loss {loss:.4f}  left {left / 60:.1f} min   "
        )
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def plot_curves(run_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(l) for l in (run_dir / "metrics.jsonl").read_text().splitlines() if l.strip()]
    train = [(r["step"], r["loss"]) for r in rows if "loss" in r]
    val = [(r["step"], r["val_nll"]) for r in rows if "val_nll" in r]
    fig, ax = plt.subplots(figsize=(6, 4))
    if train:
        ax.plot(*zip(*train), label="train loss (dropout on)", lw=1)
    if val:
        ax.plot(*zip(*val), "o-", label="validation NLL (dropout off)")
    ax.set_xlabel("step")
    ax.set_ylabel("nats per dimension")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = run_dir / "curves.tmp.png"
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(run_dir / "curves.png")


def train(cfg: TrainConfig, run_dir, data_dir=None, resume: bool = False, progress: bool = True, stop_after: int | None = None) -> dict:
    """Train (or resume) a run; returns a summary. ``stop_after``: stop (and checkpoint) after this many
    steps of this call, as an interruption would."""
    run_dir = Path(run_dir)
    primary = jax.process_index() == 0
    if resume:
        saved = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
        if saved.to_dict() != cfg.to_dict():
            raise TrainingError(f"--resume: the configuration differs from {run_dir / 'config.json'}; resume with the saved one")
        normaliser = D.Normaliser.from_dict(json.loads((run_dir / "normaliser.json").read_text()))
    else:
        if (run_dir / "checkpoints").exists() and any((run_dir / "checkpoints").iterdir()):
            raise TrainingError(f"{run_dir} already holds checkpoints: pass --resume to continue, or choose a new --run")
        normaliser = None
    sampler, val_windows, normaliser = prepare_data(cfg, data_dir, normaliser)
    if primary:
        run_dir.mkdir(parents=True, exist_ok=True)
        cfg.save(run_dir / "config.json")
        (run_dir / "normaliser.json").write_text(json.dumps(normaliser.to_dict()))
        if not (run_dir / RIG_FILE).exists():
            capture_rig(D.split_files(data_dir, "train")[0]).save(run_dir)

    devices = jax.devices()
    if cfg.batch_size % len(devices):
        raise TrainingError(f"batch_size {cfg.batch_size} must divide evenly over {len(devices)} devices")
    optimizer = make_optimizer(cfg.peak_lr, cfg.warmup, cfg.floor_lr, cfg.clip_value, cfg.clip_norm)
    step_fn, replicated, data_sharding = data_parallel_step(cfg, optimizer, devices)

    def global_batch(raw):
        local = _model_batch(cfg, raw)
        return {k: jax.make_array_from_process_local_data(data_sharding, v) for k, v in local.items()}

    spec = registry.spec(cfg.model_type)
    key = jax.random.PRNGKey(cfg.seed)
    init_batch = _model_batch(cfg, sampler.batch(-1, whole=True))  # the same on every process
    params = jax.jit(lambda k, b: spec.init(cfg.model, k, b))(jax.random.fold_in(key, 1), init_batch)
    state = {"params": params, "opt_state": optimizer.init(params), "step": jnp.zeros((), jnp.int32), "key": key}
    state = jax.device_put(state, replicated)
    mngr = checkpoint_manager(run_dir, cfg.keep_checkpoints)
    if resume:
        state = jax.device_put(restore_latest(run_dir, state), replicated)
    import orbax.checkpoint as ocp

    eval_fn = make_eval(cfg)

    stop = {"signal": None}
    previous = {}

    def on_signal(signum, frame):
        stop["signal"] = signum

    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[s] = signal.signal(s, on_signal)
        except ValueError:  # not the main thread
            pass

    def save(step_value: int):
        if mngr.latest_step() == step_value:
            return
        # The state is replicated: save one host copy (orbax writes numpy leaves from the primary process).
        host = jax.tree_util.tree_map(lambda x: np.asarray(x.addressable_data(0)), state)
        mngr.save(step_value, args=ocp.args.StandardSave(host), force=True)
        mngr.wait_until_finished()

    metrics = open(run_dir / "metrics.jsonl", "a") if primary else None
    step = int(state["step"])
    if mngr.latest_step() is None:
        save(step)  # the initial state, so a run that fails at once still has a good checkpoint
    start_step = step
    bar = _Progress(cfg.steps, step, progress)
    status = "finished"
    t_last, n_last = time.time(), step
    last_loss = float("nan")
    # The next batch is gathered on a worker thread while the current step runs, so data never stalls a step.
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1)
    upcoming = pool.submit(sampler.batch, step)
    try:
        while step < cfg.steps:
            raw = upcoming.result()
            upcoming = pool.submit(sampler.batch, step + 1)
            state, loss, finite = step_fn(state, global_batch(raw))
            if not bool(finite):
                status = "non-finite"
                raise TrainingError(
                    f"non-finite loss or gradient at step {step}; training stopped and the last good checkpoint "
                    f"(step {mngr.latest_step()}) is kept in {run_dir / 'checkpoints'}. Lower peak_lr or clip_norm."
                )
            step += 1
            last_loss = float(loss)
            if step % cfg.log_every == 0 or step == cfg.steps:
                now = time.time()
                rate = (step - n_last) / max(now - t_last, 1e-9)
                t_last, n_last = now, step
                lr = float(optimizer_lr(cfg, step))
                if metrics:
                    metrics.write(json.dumps({"step": step, "loss": last_loss, "lr": lr, "steps_per_s": rate, "time": now}) + "\n")
                    metrics.flush()
                bar.update(step, last_loss)
            if eval_fn is not None and (step % cfg.val_every == 0 or step == cfg.steps):
                val = evaluate_windows(cfg, state["params"], val_windows, eval_fn=eval_fn)
                if metrics:
                    metrics.write(json.dumps({"step": step, "val_nll": val, "val_bits_per_frame": val * cfg.model.pose_dim / math.log(2)}) + "\n")
                    metrics.flush()
                    plot_curves(run_dir)
            if step % cfg.checkpoint_every == 0:
                save(step)
            if stop["signal"] is not None or (stop_after is not None and step - start_step >= stop_after):
                status = "interrupted"
                break
        if status in ("finished", "interrupted"):
            save(step)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        bar.close()
        if metrics:
            metrics.close()
        for s, h in previous.items():
            signal.signal(s, h)
    if primary and (run_dir / "metrics.jsonl").exists():
        plot_curves(run_dir)
    return {"status": status, "step": step, "loss": last_loss, "run_dir": str(run_dir), "state": state}


def optimizer_lr(cfg: TrainConfig, step: int):
    from .optim import noam_schedule

    return noam_schedule(cfg.peak_lr, cfg.warmup, cfg.floor_lr)(step - 1)
