"""A run directory: everything a training run saves, and the one place that reads and writes it.

Layout::

    run_dir/config.json         the full configuration (model and training), :class:`~.config.TrainConfig`
    run_dir/normaliser.json     feature means and standard deviations (sampling and evaluation use them)
    run_dir/skeleton.json       the pose's joint names (pose-vector order) and each joint's parent index
    run_dir/rig.json            the capture's BVH rig (hierarchy, channels, units), for BVH output
    run_dir/start.json          where sampling starts: ``tau`` frames of a real training walk (pose vectors)
    run_dir/metrics.jsonl       one JSON object per logged step or validation
    run_dir/curves.png          training and validation curves
    run_dir/checkpoints/<step>  orbax checkpoints (written atomically; the last ``keep_checkpoints`` kept)

Every JSON file is written to a temporary name and renamed, so a crash never leaves half a file. A checkpoint
holds the parameters, the optimiser state, the step and the random key.

``RUN@STEP`` (``~/runs/walk@4500``) names the run at one of its kept checkpoints: sampling and evaluation read
that step's parameters and the metrics logged up to it; training refuses it (a run resumes from its latest).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..data.dataset import Normaliser
from ..data.rig import RIG_FILE, Rig, load_rig
from . import pretrained
from .config import TrainConfig

CONFIG_FILE = "config.json"
NORMALISER_FILE = "normaliser.json"
SKELETON_FILE = "skeleton.json"
START_FILE = "start.json"
METRICS_FILE = "metrics.jsonl"
CURVES_FILE = "curves.png"
CHECKPOINTS = "checkpoints"


class RunError(RuntimeError):
    """A run directory that cannot be used as asked (the message names the file)."""


def write_json(path: Path, value) -> None:
    """``value`` as JSON at ``path``, atomically (a temporary file renamed over it)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(value, indent=1))
    tmp.replace(path)


def _read_json(path: Path, what: str):
    if not path.exists():
        raise RunError(f"{path}: missing ({what}); is {path.parent} a run directory written by `moglow-jax train`?")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"{path}: not valid JSON ({e})") from None


class Run:
    """A run directory at ``path`` (created by :meth:`create`, read by the other methods); ``path@STEP`` pins a step."""

    def __init__(self, path):
        text, self.step = str(path), None
        self.pretrained = text.startswith(pretrained.PREFIX)
        if self.pretrained:  # a model shipped with the package (moglow_jax.pretrained)
            self.path = pretrained.resolve(text)
            return
        pinned = re.fullmatch(r"(.+)@(\d+)", text)
        if pinned and not Path(text).exists():  # a directory really named "x@12" is still itself
            text, self.step = pinned.group(1), int(pinned.group(2))
        self.path = Path(text)

    def __repr__(self) -> str:
        return f"Run({str(self.path) + ('' if self.step is None else f'@{self.step}')!r})"

    # ------------------------------------------------------------------------------------ files

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS_FILE

    @property
    def curves_path(self) -> Path:
        return self.path / CURVES_FILE

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / CHECKPOINTS

    def exists(self) -> bool:
        return (self.path / CONFIG_FILE).exists()

    def create(self, cfg: TrainConfig, normaliser: Normaliser, joints, parents, rig: Rig | None = None,
               start: dict | None = None) -> None:
        """Write the configuration, normaliser, skeleton, sampling start (``{"clip", "first_frame", "pose_vectors"}``,
        and for a style-conditioned run ``"styles"``: one such start per style) and (if not already there) the rig."""
        self.path.mkdir(parents=True, exist_ok=True)
        cfg.save(self.path / CONFIG_FILE)
        write_json(self.path / NORMALISER_FILE, normaliser.to_dict())
        self.save_skeleton(joints, parents)
        if start is not None:
            d = _start_json(start)
            if "styles" in start:
                d["styles"] = {name: _start_json(one) for name, one in start["styles"].items()}
            write_json(self.path / START_FILE, d)
        if rig is not None and not (self.path / RIG_FILE).exists():
            rig.save(self.path)

    def config(self) -> TrainConfig:
        d = _read_json(self.path / CONFIG_FILE, "the run's configuration")
        try:
            return TrainConfig.from_dict(d)
        except (TypeError, ValueError) as e:
            raise RunError(f"{self.path / CONFIG_FILE}: not a configuration this version reads ({e})") from None

    def normaliser(self) -> Normaliser:
        return Normaliser.from_dict(_read_json(self.path / NORMALISER_FILE, "the feature normaliser"))

    def save_skeleton(self, joints, parents) -> None:
        joints, parents = [str(j) for j in joints], [int(p) for p in parents]
        if len(joints) != len(parents):
            raise RunError(f"skeleton: {len(joints)} joint names but {len(parents)} parents")
        write_json(self.path / SKELETON_FILE, {"joints": joints, "parents": parents})

    def skeleton(self) -> tuple[list[str], list[int]]:
        """``(joint names, parent indices)`` of the pose, in pose-vector order (-1: no parent)."""
        path = self.path / SKELETON_FILE
        if not path.exists() and (self.path / RIG_FILE).exists():  # runs saved before skeleton.json
            rig = self.rig()
            return list(rig.pose_joints), rig.pose_parents()
        d = _read_json(path, "the pose's joint names and parents")
        return list(d["joints"]), [int(p) for p in d["parents"]]

    def rig(self) -> Rig:
        return load_rig(self.path)

    def bone_lengths(self) -> np.ndarray | None:
        """``(J,)``: the rig's bone lengths in metres between each pose joint and its parent (the lengths of the BVH
        files it writes; NaN for the root), or None for a run saved without a rig."""
        if not (self.path / RIG_FILE).exists():
            return None
        from ..data.bones import bone_lengths
        from ..data.features import Skeleton, world_positions

        rig = self.rig()
        world = world_positions(rig.empty_bvh(1, rig.fps), Skeleton(tuple(rig.pose_joints)))
        return bone_lengths(world, self.skeleton()[1])[0]

    def start(self, style: str | None = None) -> dict | None:
        """The sampling start saved at training (``pose_vectors`` as an array ``(tau, D)``), or None for a run saved
        before runs kept one (sampling then starts from the mean pose). ``style``: that style's start, where the run
        saved one per style (style-conditioned runs), else the run's one start."""
        if not (self.path / START_FILE).exists():
            return None
        d = _read_json(self.path / START_FILE, "the sampling start")
        d = d.get("styles", {}).get(style, d) if style else d
        return {k: v for k, v in d.items() if k != "styles"} | {"pose_vectors": np.asarray(d["pose_vectors"], np.float64)}

    # ------------------------------------------------------------------------------ metrics

    def append_metrics(self, row: dict) -> None:
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def metrics(self) -> list[dict]:
        """The logged rows, in order (of a pinned run: those up to its step)."""
        if not self.metrics_path.exists():
            return []
        rows = [json.loads(line) for line in self.metrics_path.read_text().splitlines() if line.strip()]
        return rows if self.step is None else [r for r in rows if r.get("step", 0) <= self.step]

    # -------------------------------------------------------------------------- checkpoints

    def checkpoint_manager(self, keep: int = 1000):
        import orbax.checkpoint as ocp

        options = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False, create=True)
        return ocp.CheckpointManager(self.checkpoint_dir.absolute(), options=options)

    def has_checkpoints(self) -> bool:
        return self.checkpoint_dir.exists() and any(self.checkpoint_dir.iterdir())

    def _restore(self, manager, args):
        """The latest (or pinned) checkpoint, or a RunError naming it when it cannot be read, with the previous one offered."""
        step = manager.latest_step()
        if step is None:
            raise RunError(f"no checkpoint in {self.checkpoint_dir}")
        if self.step is not None:
            kept = sorted(manager.all_steps())
            if self.step not in kept:
                raise RunError(f"{self.path}@{self.step}: no checkpoint at step {self.step} in {self.checkpoint_dir} "
                               f"(kept: {', '.join(map(str, kept))})")
            step = self.step
        try:
            return manager.restore(step, args=args)
        except Exception as e:  # orbax and tensorstore raise many kinds for a damaged checkpoint
            earlier = [s for s in manager.all_steps() if s < step]
            offer = (f"the previous checkpoint is step {max(earlier)}: move the damaged one aside "
                     f"(mv {self.checkpoint_dir / str(step)} {self.checkpoint_dir / (str(step) + '.damaged')}) and "
                     f"run the command again" if earlier else "there is no earlier checkpoint")
            raise RunError(f"checkpoint {step} in {self.checkpoint_dir} cannot be read ({type(e).__name__}: "
                           f"{str(e)[:200]}); {offer}") from None

    def _upgrade(self, cfg: TrainConfig, params):
        from ..models import registry

        return registry.spec(cfg.model_type).upgrade_params(params)

    def restore_state(self, state_like, manager=None):
        """The latest checkpoint's training state, shaped like ``state_like``."""
        import jax
        import orbax.checkpoint as ocp

        manager = manager or self.checkpoint_manager()
        abstract = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), state_like)
        try:
            return self._restore(manager, ocp.args.StandardRestore(abstract))
        except RunError:
            raw = self._restore(manager, ocp.args.StandardRestore())["params"]
            if self._upgrade(self.config(), raw) is not raw:
                raise RunError(f"the checkpoints in {self.checkpoint_dir} hold parameters in the layout of an earlier "
                               f"version of moglow-jax: sampling and evaluation read them (converted), but training "
                               f"cannot resume from them; start a new run directory") from None
            raise

    def load(self) -> tuple[TrainConfig, dict, Normaliser]:
        """Configuration, parameters (of the latest or pinned checkpoint) and normaliser, for sampling and evaluation."""
        import orbax.checkpoint as ocp

        if not self.exists():
            raise RunError(f"{self.path} is not a run directory (no {CONFIG_FILE})")
        if self.pretrained:
            pretrained.verify(self.path)  # before any of its files is read
        cfg, normaliser = self.config(), self.normaliser()
        if self.pretrained:
            return cfg, self._upgrade(cfg, pretrained.load_params(self.path)), normaliser
        restored = self._restore(self.checkpoint_manager(), ocp.args.StandardRestore())
        return cfg, self._upgrade(cfg, restored["params"]), normaliser


def _start_json(start: dict) -> dict:
    return {"clip": start["clip"], "first_frame": int(start["first_frame"]),
            "pose_vectors": np.asarray(start["pose_vectors"]).tolist()}


def load_params(run_dir) -> tuple[TrainConfig, dict, Normaliser]:
    """``Run(run_dir).load()``: configuration, latest parameters and normaliser."""
    return Run(run_dir).load()
