"""Devices: the CPU split into several XLA devices for data parallelism, and JAX's multi-process start-up.

Both must run before JAX initialises its backends (before any JAX operation); the ``moglow-jax train`` command
calls them first.
"""

from __future__ import annotations

import os

import jax


class DeviceError(ValueError):
    """A device setting that cannot be honoured (the message names the option)."""


def backends_initialized() -> bool | None:
    """Whether JAX has created its backends (after which the CPU device count is fixed); None if unknown.

    JAX has no public query for this, so this is the one place that reads a private module
    (``jax._src.xla_bridge``); it is tested, and returns None when a JAX version moves it. It matters because,
    once the backends exist, ``jax.config.update("jax_num_cpu_devices", n)`` with the value already set does not
    raise, and the change would be silently ignored.
    """
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:
        return None
    return bool(backends_are_initialized())


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None) -> None:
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
#: products are then too small to keep several cores busy (the measurement behind it: benchmarks/README.md).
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
            raise DeviceError(f"--cpu-devices must be a whole number or 'auto', got {requested!r}") from None
        if n < 1 or per_process % n:
            raise DeviceError(f"--cpu-devices {n} must be >= 1 and divide the per-process batch of {per_process}")
        return n
    if hidden is not None and per_process * hidden > SPLIT_CPU_MAX_BATCH_HIDDEN:
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(d for d in range(1, min(cores, per_process) + 1) if per_process % d == 0)


def split_cpu_into_devices(n: int) -> int:
    """Expose the host CPU as ``n`` XLA devices, so that data-parallel training (one batch slice per device,
    see :func:`make_train_step`) keeps every core busy in the recurrences: a time step's small matrix product
    runs on one core, so one device leaves the others idle there (measured: benchmarks/README.md). Results are the
    same up to float rounding (the gradient is a mean of per-device
    means). Only the CPU platform is affected, and it must be called before JAX initialises its backends
    (before any JAX operation); returns the device count set, or 0 when it was too late (JAX keeps its
    current devices)."""
    if n <= 1:
        return 1
    if backends_initialized():
        return 0
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # backends already initialised: keep what is there
        return 0
    return n
