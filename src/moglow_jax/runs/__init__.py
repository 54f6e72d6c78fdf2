"""Runs: a run's configuration (:mod:`.config`) and its directory on disk (:mod:`.run_dir`), which the trainer,
the sampler, the evaluation and the CLI all save and load through."""

from .config import RESUMABLE_KEYS, TRAIN_PRESETS, TrainConfig, build_config, resume_config
from .run_dir import Run, RunError, load_params

__all__ = ["RESUMABLE_KEYS", "Run", "RunError", "TRAIN_PRESETS", "TrainConfig", "build_config", "load_params",
           "resume_config"]
