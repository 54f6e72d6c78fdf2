"""A style judge: a classifier of the seven capture styles (and of the content: walk, turn, run) from motion.

Researchers judge style control by the recognition accuracy of a classifier trained on real motion, on generated
motion next to real. The judge reads what every model produces, whatever its features: per frame the local joint
positions (metres, in the frame of the smoothed root, ``(J, 3)``) and, unless ``controls=False``, the control
(forward and lateral displacement in metres per frame, heading change in radians per frame), over windows of
``window`` frames (2 s at 20 fps). A judge of the poses alone reads style only from how the body moves: along a
path a user draws, the control (the path's speed and turns) is the same whatever style was asked for, so a judge
that reads the control also reads the path. Each window's joint positions are taken about their mean over the
window: the capture's seven styles were performed by three people, whose body proportions would otherwise identify
a group of styles without any motion being read. A non-causal temporal convolution (three width-5 layers, dilations
1, 2, 4, ReLU), averaged over the window, then one linear head per label. A clip's probabilities are the mean of
its windows' (stride ``window // 4``).

Trained on the train split (each clip and its mirror image), the checkpoint with the best validation accuracy
kept; its test accuracy and confusion matrix (rows: true style, columns: judged) are in ``report.json``. Saved in
a folder: ``config.json`` (settings, feature normalisation, labels), ``params.npz``, ``metrics.jsonl``,
``report.json``; every file written atomically.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data import dataset as D
from ..data.features import DEFAULT_FEATURES, FeatureSettings, mirror
from ..runs.run_dir import write_json

#: The content head's classes: the capture's turns (left and right) are one class.
CONTENT_CLASSES = ("walk", "turn", "run")
CONTENT_OF = {"walk": "walk", "walk-turn-left": "turn", "walk-turn-right": "turn", "run": "run"}


@dataclass(frozen=True)
class JudgeConfig:
    window: int = 40
    hidden: int = 64
    steps: int = 3000
    batch_size: int = 64
    learning_rate: float = 1e-3
    val_every: int = 250
    seed: int = 0
    controls: bool = True  # read the control beside the poses (False: the poses alone)

    @property
    def control_columns(self) -> int:
        return 3 if self.controls else 0


class JudgeNet(nn.Module):
    hidden: int
    styles: int = len(D.STYLES)
    contents: int = len(CONTENT_CLASSES)

    @nn.compact
    def __call__(self, x):  # (batch, frames, features) -> style logits, content logits
        for dilation in (1, 2, 4):
            x = nn.relu(nn.Conv(self.hidden, (5,), kernel_dilation=dilation)(x))
        h = jnp.mean(x, axis=1)
        return nn.Dense(self.styles)(h), nn.Dense(self.contents)(h)


def frame_features(poses: np.ndarray, controls: np.ndarray, with_controls: bool = True) -> np.ndarray:
    """``(F, 3J + 3)``: local joint positions ``(F, J, 3)`` and controls ``(F, 3)`` side by side (``(F, 3J)``, the
    positions alone, without ``with_controls``)."""
    poses, controls = np.asarray(poses), np.asarray(controls)
    if poses.ndim != 3 or poses.shape[-1] != 3 or controls.shape != (len(poses), 3):
        raise ValueError(f"style judge: poses must be (frames, joints, 3) and controls (frames, 3), got "
                         f"{poses.shape} and {controls.shape}")
    positions = poses.reshape(len(poses), -1)
    return np.concatenate([positions, controls], axis=1) if with_controls else positions


def centred(windows: np.ndarray, control_columns: int = 3) -> np.ndarray:
    """Windows ``(N, T, 3J + control_columns)`` with each joint coordinate taken about its mean over the window
    (the last ``control_columns``, the controls, as they are): how the joints move, not the body's proportions."""
    out = windows.copy()
    joints = slice(0, out.shape[-1] - control_columns)
    out[..., joints] -= out[..., joints].mean(axis=1, keepdims=True)
    return out


def _windows(x: np.ndarray, window: int, stride: int, control_columns: int) -> np.ndarray:
    if len(x) <= window:
        return centred(x[None], control_columns)
    starts = range(0, len(x) - window + 1, stride)
    return centred(np.stack([x[s : s + window] for s in starts]), control_columns)


class StyleJudge:
    """A trained judge (:func:`train_judge`, or :meth:`load` from its folder)."""

    def __init__(self, cfg: JudgeConfig, params, mean: np.ndarray, std: np.ndarray, joints: list[str]):
        self.cfg, self.params, self.mean, self.std, self.joints = cfg, params, mean, std, list(joints)
        net = JudgeNet(cfg.hidden)
        self._logits = jax.jit(lambda p, x: net.apply(p, x))

    @classmethod
    def load(cls, folder) -> StyleJudge:
        folder = Path(folder)
        if not (folder / "config.json").exists() or not (folder / "params.npz").exists():
            raise FileNotFoundError(f"{folder} is not a style judge (no config.json and params.npz); train one with "
                                    f"`moglow-jax judge --out {folder}`")
        meta = json.loads((folder / "config.json").read_text())
        with np.load(folder / "params.npz") as z:
            flat = {k: z[k] for k in z.files}
        params = _unflatten(flat)
        return cls(JudgeConfig(**meta["config"]), params, np.asarray(meta["mean"]), np.asarray(meta["std"]),
                   meta["joints"])

    def save(self, folder) -> None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / "config.json", {"config": asdict(self.cfg), "mean": self.mean.tolist(),
                                              "std": self.std.tolist(), "joints": self.joints,
                                              "styles": list(D.STYLES), "contents": list(CONTENT_CLASSES)})
        tmp = folder / f"params.{os.getpid()}.tmp.npz"
        np.savez(tmp, **_flatten(self.params))
        tmp.replace(folder / "params.npz")

    def _normalised(self, poses, controls) -> np.ndarray:
        x = frame_features(poses, controls, self.cfg.controls)
        if x.shape[1] != len(self.mean):
            raise ValueError(f"style judge: trained on {len(self.joints)} joints ({len(self.mean)} features per frame), "
                             f"got poses of {np.asarray(poses).shape[1]} joints")
        return ((x - self.mean) / self.std).astype(np.float32)

    def windows(self, poses: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The windows the judge reads from one clip, ``(N, window, features)``: normalised, each joint coordinate
        about its mean over the window, stride ``window // 4``."""
        return _windows(self._normalised(poses, controls), self.cfg.window, max(1, self.cfg.window // 4),
                        self.cfg.control_columns)

    def window_logits(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Style logits ``(N, 7)`` and content logits ``(N, 3)`` of :meth:`windows`."""
        # Padded to a power of two (each window is judged on its own, so padding changes no logit): clips of many
        # lengths share a few compiled programs instead of one each.
        w = np.asarray(windows, np.float32)
        padded = np.zeros((max(8, 1 << (len(w) - 1).bit_length()), *w.shape[1:]), np.float32)
        padded[: len(w)] = w
        style, content = self._logits(self.params, padded)
        return np.asarray(style)[: len(w)], np.asarray(content)[: len(w)]

    def probabilities(self, poses: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One clip's ``(style probabilities (7,), content probabilities (3,))``: the mean over its windows."""
        style, content = (_softmax(a) for a in self.window_logits(self.windows(poses, controls)))
        return style.mean(0), content.mean(0)

    def judge_clips(self, clips: list[tuple[np.ndarray, np.ndarray, str]]) -> dict:
        """Accuracy and confusion matrix over ``[(poses, controls, true style), ...]`` (rows: true, columns: judged),
        with the mean probabilities per true style."""
        confusion = np.zeros((len(D.STYLES), len(D.STYLES)), int)
        probs = {s: [] for s in D.STYLES}
        for poses, controls, style in clips:
            p, _ = self.probabilities(poses, controls)
            confusion[D.STYLES.index(style), int(np.argmax(p))] += 1
            probs[style].append(p)
        per_style = {s: float(confusion[i, i] / confusion[i].sum()) for i, s in enumerate(D.STYLES) if confusion[i].sum()}
        return {"accuracy": float(np.trace(confusion) / max(confusion.sum(), 1)), "clips": int(confusion.sum()),
                "per_style_accuracy": per_style, "confusion": confusion.tolist(),
                "mean_probabilities": {s: np.mean(v, 0).tolist() for s, v in probs.items() if v}}


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def _flatten(params) -> dict:
    return {"/".join(str(getattr(k, "key", k)) for k in path): np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]}


def _unflatten(flat: dict) -> dict:
    out: dict = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = jnp.asarray(value)
    return out


def labelled_clips(split: str, data_dir=None, settings: FeatureSettings = DEFAULT_FEATURES, max_clips: int = 0,
                   mirrored: bool = False) -> list[tuple[np.ndarray, np.ndarray, str, str]]:
    """``[(poses, controls, style, content class), ...]`` of a split's clips of the seven styles (and their
    mirror images with ``mirrored``)."""
    out = []
    for c in D.load_split(split, data_dir, settings, max_clips=max_clips):
        if c.style not in D.STYLES or c.content not in CONTENT_OF:
            continue
        for f in (c.features, mirror(c.features)) if mirrored else (c.features,):
            out.append((f.poses, f.controls, c.style, CONTENT_OF[c.content]))
    return out


def train_judge(out_dir, data_dir=None, cfg: JudgeConfig = JudgeConfig(), max_clips: int = 0,
                progress: bool = True) -> dict:
    """Train a judge on the train split, keep the best on validation, score the test split; returns the report."""
    train = labelled_clips("train", data_dir, max_clips=max_clips, mirrored=True)
    val = labelled_clips("val", data_dir, max_clips=max_clips // 4 if max_clips else 0)
    test = labelled_clips("test", data_dir, max_clips=max_clips // 4 if max_clips else 0)
    if not train or not val:
        raise ValueError(f"style judge: no labelled clips in {data_dir} (train {len(train)}, val {len(val)})")
    feats = [frame_features(p, c, cfg.controls) for p, c, _, _ in train]
    stacked = np.concatenate(feats)
    mean, std = stacked.mean(0), stacked.std(0) + 1e-6
    skeleton = D.load_split("train", data_dir, max_clips=1)[0].features.skeleton
    judge = StyleJudge(cfg, None, mean, std, list(skeleton.pose_joints))
    xs = [((f - mean) / std).astype(np.float32) for f in feats]
    style_y = np.array([D.STYLES.index(s) for _, _, s, _ in train])
    content_y = np.array([CONTENT_CLASSES.index(k) for _, _, _, k in train])
    long_enough = [i for i, x in enumerate(xs) if len(x) >= cfg.window]
    rng = np.random.default_rng(cfg.seed)

    net = JudgeNet(cfg.hidden)
    params = net.init(jax.random.PRNGKey(cfg.seed), jnp.zeros((1, cfg.window, stacked.shape[1]), jnp.float32))
    optimiser = optax.adam(cfg.learning_rate)
    opt_state = optimiser.init(params)

    def loss_fn(p, x, ys, yc):
        style, content = net.apply(p, x)
        return (optax.softmax_cross_entropy_with_integer_labels(style, ys).mean()
                + optax.softmax_cross_entropy_with_integer_labels(content, yc).mean())

    @jax.jit
    def update(p, s, x, ys, yc):
        loss, g = jax.value_and_grad(loss_fn)(p, x, ys, yc)
        u, s = optimiser.update(g, s, p)
        return optax.apply_updates(p, u), s, loss

    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    metrics = folder / "metrics.jsonl"
    metrics.write_text("")
    best = (-1.0, None, 0)
    for step in range(1, cfg.steps + 1):
        pick = rng.choice(long_enough, cfg.batch_size)
        starts = [rng.integers(0, len(xs[i]) - cfg.window + 1) for i in pick]
        batch = centred(np.stack([xs[i][s : s + cfg.window] for i, s in zip(pick, starts)]), cfg.control_columns)
        params, opt_state, loss = update(params, opt_state, jnp.asarray(batch), style_y[pick], content_y[pick])
        if step % cfg.val_every == 0 or step == cfg.steps:
            judge.params = params
            acc = judge.judge_clips([(p, c, s) for p, c, s, _ in val])["accuracy"]
            row = {"step": step, "loss": float(loss), "val_style_accuracy": acc}
            with open(metrics, "a") as f:
                f.write(json.dumps(row) + "\n")
            if progress:
                print(json.dumps(row), flush=True)
            if acc > best[0]:
                best = (acc, params, step)
    judge.params = best[1]
    judge.save(folder)
    report = {"chosen_step": best[2], "val": judge.judge_clips([(p, c, s) for p, c, s, _ in val]),
              "test": judge.judge_clips([(p, c, s) for p, c, s, _ in test]) if test else None,
              "test_content_accuracy": _content_accuracy(judge, test) if test else None,
              "styles": list(D.STYLES), "chance": 1 / len(D.STYLES)}
    write_json(folder / "report.json", report)
    return report


def _content_accuracy(judge: StyleJudge, clips) -> float:
    hits = [int(np.argmax(judge.probabilities(p, c)[1])) == CONTENT_CLASSES.index(k) for p, c, _, k in clips]
    return float(np.mean(hits))
