"""What training shows while it runs: a progress bar and the training curves."""

from __future__ import annotations

import sys
import time

import jax

from ..runs.run_dir import Run


class Progress:
    """A one-line progress bar on stderr (primary process only)."""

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


def plot_curves(run: Run) -> None:
    """``curves.png``: training loss and validation NLL against the step, from ``metrics.jsonl`` (atomic write)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = run.metrics()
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
    tmp = run.curves_path.with_name("curves.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(run.curves_path)
