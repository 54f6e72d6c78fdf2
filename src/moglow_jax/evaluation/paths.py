"""Paths as an evaluation: sample runs along synthetic paths (and CSV files) at walking and running speeds, score
the motion as the split evaluation does, next to real clips of the same content, and roll out 10,000 frames.

For each run, path and speed the autoregressive models sample ``samples`` characters along the path's controls
(:func:`moglow_jax.synthesis.paths.make_path`, smoothed as the run's data were), starting from the mean pose
(``start="mean"``) or from the first ``tau`` frames of real clips of the same content spread over the split
(``start="real"``, :func:`start_clips`), and the frames after ``tau`` are scored: skating, contact speed, stance
fraction, jerk, diversity, the Fréchet kinetic distance against the real clips of that content (both cut into
:data:`PIECE_FRAMES`-frame pieces), and the same after foot locking. The real rows are the split's clips of that
content (``walk``: walks and turns; ``run``: runs). Long rollouts: one ``rollout_frames``-frame sample per path and
speed, counted for non-finite frames and frames more than 5 cm outside the training data's range of local joint
positions.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..data import dataset as D
from ..data.features import place_poses
from ..models import registry
from ..runs.run_dir import load_params
from ..synthesis import paths as P
from ..synthesis.generate import DEFAULT_TEMPERATURE
from . import metrics as M
from .evaluate import locked_metrics, motion_metrics

#: Walking and running speeds (m/s): the data's typical speeds (``experiments/locomotion/HISTORY.md``).
SPEEDS = {"walk": 1.2, "run": 2.6}
CONTENT = {"walk": ("walk", "walk-turn-left", "walk-turn-right"), "run": ("run",)}
PIECE_FRAMES = 64
EXCURSION_M = 0.05


def pose_range(cfg, data_dir=None) -> tuple[np.ndarray, np.ndarray]:
    """Per joint coordinate ``(J, 3)``, the [min, max] of the model's training clips' local poses (metres, root
    frame): the clips ``cfg.max_clips`` selects, as training took them."""
    clips = D.load_split("train", data_dir, cfg.features, max_clips=cfg.max_clips)
    real = np.concatenate([c.features.poses for c in clips])
    return real.min(0), real.max(0)


def outside(poses: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """How far (m) each coordinate of ``poses (..., J, 3)`` lies outside [lo, hi]; 0 inside."""
    with np.errstate(invalid="ignore"):
        return np.maximum(poses - hi, lo - poses).clip(0)


def _pieces(worlds, fps):
    """Kinetic features of every whole :data:`PIECE_FRAMES`-frame piece (none for shorter motion: the Fréchet
    distance is then NaN)."""
    out = [M.kinetic_features(w[s : s + PIECE_FRAMES], fps) for w in worlds
           for s in range(0, len(w) - PIECE_FRAMES + 1, PIECE_FRAMES)]
    return np.stack(out) if out else np.zeros((0, 2 * worlds[0].shape[1]))


def _rollout(cfg, params, normaliser, controls: np.ndarray, x0: np.ndarray, temperature: float, seed: int):
    """Joints ``(B, F, J, 3)`` and contacts for controls ``(B, F, C)`` (world units), frames after ``tau``; every
    path of one length reuses one compiled rollout."""
    m = cfg.model
    c = jnp.asarray(normaliser.controls(controls).astype(np.float32))
    n = controls.shape[1] - m.tau - m.lookahead
    z = registry.compiled_rollout(cfg.model_type, m)(params, jax.random.PRNGKey(seed), c, jnp.asarray(x0), temperature, n)
    return normaliser.joints_and_contacts(np.asarray(z, np.float64))


def start_clips(pool: list, count: int) -> list:
    """``count`` clips of ``pool`` spread evenly over it (``pool[i * len(pool) // count]``; each clip once while
    ``count <= len(pool)``). A split's files are sorted by content and style, so the starts mix the styles instead
    of taking the first clips, which are all of one style and would set the samples' style through their history."""
    return [pool[i * len(pool) // count] for i in range(count)]


def _starts(cfg, normaliser, clips, content: str, count: int, start: str) -> tuple[np.ndarray, list[str]]:
    """Start poses ``(count, tau, D)`` (normalised) and the names of the clips they come from."""
    m = cfg.model
    if start == "mean":
        return np.zeros((count, m.tau, m.pose_dim), np.float32), []
    pool = start_clips([c for c in clips if c.content in CONTENT[content] and c.features.num_frames >= m.tau], count)
    x0 = np.stack([normaliser.poses(c.features.pose_vectors()[: m.tau]) for c in pool]).astype(np.float32)
    return x0, [c.name for c in pool]


def evaluate_paths(runs, out_dir, path_names=tuple(P.BUILT_IN), csv_files=(), speeds=None, frames: int = 400,
                   samples: int = 3, temperature: float = DEFAULT_TEMPERATURE, seed: int = 0,
                   rollout_frames: int = 10_000,
                   data_dir=None, split: str = "test", start: str = "real", lock: bool = True,
                   max_clips: int = 0) -> dict:
    """Score ``runs`` along paths; writes ``paths.json`` and ``paths.md`` to ``out_dir`` and returns the summary.

    The real clips compared with (and the starting poses for ``start="real"``) are those of ``split``, or a
    :func:`~moglow_jax.data.dataset.spread` subset of ``max_clips`` of them."""
    if start not in ("mean", "real"):
        raise ValueError(f"evaluate --paths: start must be 'mean' or 'real', got {start!r}")
    speeds = dict(speeds or SPEEDS)
    unknown = [p for p in path_names if p not in P.BUILT_IN]
    if unknown:
        raise ValueError(f"evaluate --paths: unknown path(s) {unknown}; choose from {sorted(P.BUILT_IN)} or give CSV files")
    routes = [(name, None) for name in path_names] + [(Path(f).name, str(f)) for f in csv_files]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, real_rows = [], {}
    for run in runs:
        cfg, params, normaliser = load_params(run)
        if not registry.spec(cfg.model_type).autoregressive:
            raise ValueError(f"evaluate --paths: {run} is a {cfg.model_type} model; paths take autoregressive models")
        m = cfg.model
        clips = D.load_split(split, data_dir, cfg.features, max_clips=max_clips)
        joints = list(clips[0].features.skeleton.pose_joints)
        toes = [joints.index(n) for n in ("Toes_L", "Toes_R")]
        for content in speeds:
            if content not in real_rows:
                real = [place_poses(c.features.poses, c.features.root) for c in clips if c.content in CONTENT[content]]
                if not real:
                    raise ValueError(f"evaluate --paths: no {content} clips among the {len(clips)} clips of the "
                                     f"{split} split to compare with (raise --max-clips)")
                real_rows[content] = {**motion_metrics(real, cfg.fps, toes), "clips": len(real),
                                      "_features": _pieces(real, cfg.fps)}
        lo, hi = pose_range(cfg, data_dir) if rollout_frames else (None, None)
        for content, speed in speeds.items():
            x0, starts_from = _starts(cfg, normaliser, clips, content, samples, start)
            for route, csv_file in routes:
                total = frames + m.tau + m.lookahead
                root, controls = P.make_path(route, total, cfg.fps, speed, csv_file, cfg.root_sigma_s, cfg.heading_sigma_s)
                poses, contacts = _rollout(cfg, params, normaliser, np.repeat(controls[None], samples, 0), x0,
                                           temperature, seed)
                worlds = np.stack([place_poses(p, root[m.tau : m.tau + len(p)]) for p in poses])
                finite = np.isfinite(worlds).all(axis=(1, 2, 3))
                row = {"run": Path(run).name, "path": route, "content": content, "speed_ms": speed, "start": start,
                       "start_clips": starts_from, "temperature": temperature, "frames": int(worlds.shape[1]), "samples": samples,
                       "nonfinite_samples": int((~finite).sum())}
                good = list(worlds[finite])
                if good:
                    row.update(motion_metrics(good, cfg.fps, toes))
                    row["diversity_m"] = M.diversity(worlds[finite]) if len(good) > 1 else float("nan")
                    row["frechet_kinetic"] = M.frechet_distance(real_rows[content]["_features"], _pieces(good, cfg.fps))
                    if lock:
                        c = [None if contacts is None else contacts[i] for i in np.flatnonzero(finite)]
                        row.update(locked_metrics(good, c, joints, cfg.fps, toes))
                if rollout_frames:
                    row.update(_long_rollout(cfg, params, normaliser, route, csv_file, speed, rollout_frames,
                                             x0[:1], temperature, seed, lo, hi))
                rows.append(row)
                print(json.dumps(row), flush=True)
    real = {k: {a: b for a, b in v.items() if not a.startswith("_")} for k, v in real_rows.items()}
    summary = {"split": split, "paths": [r for r, _ in routes], "speeds": speeds, "rows": rows, "real": real,
               "thresholds": {"skate_speed_ms": M.SKATE_SPEED_MS, "contact_height_m": M.CONTACT_HEIGHT_M,
                              "excursion_m": EXCURSION_M}}
    (out_dir / "paths.json").write_text(json.dumps(summary, indent=2))
    _report(out_dir / "paths.md", summary)
    return summary


def _long_rollout(cfg, params, normaliser, route, csv_file, speed, num_frames, x0, temperature, seed, lo, hi) -> dict:
    m = cfg.model
    root, controls = P.make_path(route, num_frames + m.tau + m.lookahead, cfg.fps, speed, csv_file, cfg.root_sigma_s,
                                 cfg.heading_sigma_s)
    poses, _ = _rollout(cfg, params, normaliser, controls[None], x0, temperature, seed + 1)
    finite = np.isfinite(poses[0]).all(axis=(1, 2))
    far = (outside(poses[0], lo, hi) > EXCURSION_M).any(axis=(1, 2))
    return {"rollout_frames": int(len(finite)), "rollout_nonfinite_frames": int((~finite).sum()),
            "rollout_frames_outside_5cm": int((far & finite).sum()),
            "rollout_fraction_outside_5cm": float((far & finite).sum() / len(finite))}


def _report(path: Path, summary: dict) -> None:
    cols = [("stance_fraction", "stance"), ("skate_fraction", "skating"), ("contact_speed_ms", "contact speed (m/s)"),
            ("jerk_ms3", "jerk (m/s³)"), ("diversity_m", "diversity (m)"), ("frechet_kinetic", "Fréchet kinetic"),
            ("skate_fraction_locked", "skating, locked"), ("contact_speed_ms_locked", "contact speed, locked"),
            ("root_shift_max_m", "root shift (m)"), ("rollout_fraction_outside_5cm", "long rollout: frames > 5 cm outside"),
            ("rollout_nonfinite_frames", "long rollout: non-finite frames")]

    def fmt(v, key=""):
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return "–"
        if key == "rollout_fraction_outside_5cm":  # in percent, as the 1% target is stated
            return f"{100 * v:.2f}%"
        return f"{v:.3f}" if isinstance(v, float) else str(v)

    lines = [f"# Paths ({summary['split']} split for the real rows)", "",
             "| run | path | speed (m/s) | " + " | ".join(c for _, c in cols) + " |", "|---" * (len(cols) + 3) + "|"]
    for content, real in summary["real"].items():
        cells = " | ".join(fmt(real.get(k)) for k, _ in cols)
        lines.append(f"| real {content} clips ({real['clips']}) | – | – | {cells} |")
    for r in summary["rows"]:
        lines.append(f"| {r['run']} | {r['path']} | {r['speed_ms']} | " + " | ".join(fmt(r.get(k), k) for k, _ in cols) + " |")
    path.write_text("\n".join(lines) + "\n")
