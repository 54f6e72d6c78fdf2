"""Style as a measured control: a style judge's accuracy on a style-conditioned model's samples, next to real.

For every style-conditioned run, per requested style: the judge's accuracy on the real clips of a split (the
ceiling), on samples along those clips' own controls asked for the clip's style, and on samples along synthetic
paths asked for each style; the ratio sample / real (target: at least 0.8 for every style); and the motion
metrics of the samples, per style, along the controls and (``paths``) along the synthetic paths. Writes
``style.json`` and ``style.md``.

Samples along a clip's controls start from the clip's own first frames (as the split evaluation does). Samples along
the synthetic paths start from a training walk of the requested style (``start="style"``, what ``moglow-jax
sample --style`` starts from: the run's per-style starts, or for a run saved without them the same choice made
from the train split), from the run's one walking start for every style alike (``start="walk"``: a ``normal``
walk, so only the request can change the style), or from the mean pose (``start="mean"``); a run saved without a
start starts from the mean pose and says so. The paths are walked at 1.2 m/s for every style (``path_speed="walk"``)
or each at its own style's typical walking speed (``path_speed="style"``: the median ground speed of the split's
walks of that style, :func:`style_walk_speeds`), so that the speed asked for is not itself a style.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..data import dataset as D
from ..data.features import place_poses
from ..data.starts import style_starts
from ..models import registry
from ..runs.run_dir import Run, load_params
from ..synthesis import paths as P
from ..synthesis.generate import DEFAULT_TEMPERATURE
from ..synthesis.styles import strengthen, style_strengths, style_vector
from .evaluate import generate_along_clips, motion_metrics
from .paths import CONTENT, SPEEDS
from .style_judge import StyleJudge

#: Share of the judge's accuracy on real clips that its accuracy on samples must reach, per style.
TARGET_RATIO = 0.8


def is_style_conditioned(cfg) -> bool:
    return bool(getattr(cfg, "condition_on_style", False)) and getattr(cfg.model, "global_dim", 0) == len(D.STYLES)


def _accuracy(judged: dict, style: str) -> float:
    return judged["per_style_accuracy"].get(style, float("nan"))


def _styles_rollout(cfg, params, samples: int, temperature: float, seed: int, start_poses: np.ndarray | None = None,
                    style_strength: float | dict = 1.0):
    """``rollout(normaliser, controls (F, 3)) -> local poses (7 * samples, F, J, 3)``: every style's samples along
    one path in one batch (style ``i``'s samples first at ``i * samples``), compiled once for every path of the same
    length; they start from ``start_poses``, pose vectors in the data's units, ``(tau, D)`` for every style or
    ``(7, tau, D)`` one per style, or from the mean pose (None); ``controls`` is ``(F, 3)`` for every style alike or
    ``(7, F, 3)`` one path per style."""
    import jax
    import jax.numpy as jnp

    m = cfg.model
    strength = style_strengths(style_strength)
    vectors = np.stack([strengthen(style_vector(name), strength[name]) for name in D.STYLES])
    g = jnp.asarray(np.repeat(vectors, samples, axis=0))
    compiled = registry.compiled_rollout(cfg.model_type, m)

    def rollout(normaliser, controls):
        c = normaliser.controls(controls).astype(np.float32)
        c = np.repeat(c, samples, axis=0) if c.ndim == 3 else np.broadcast_to(c, (len(g),) + c.shape)
        first = (np.zeros((1, m.tau, m.pose_dim), np.float32) if start_poses is None
                 else normaliser.poses(np.asarray(start_poses).reshape(-1, m.tau, m.pose_dim)).astype(np.float32))
        x0 = np.repeat(first, len(g) // len(first), axis=0)
        n = c.shape[1] - m.tau - m.lookahead
        x = np.asarray(compiled(params, jax.random.PRNGKey(seed), jnp.asarray(c), jnp.asarray(x0), temperature, n, g))
        x = np.concatenate([x0, x], axis=1)
        return normaliser.joints_and_contacts(x.astype(np.float64))[0]

    return rollout


def style_walk_speeds(clips, fps: float) -> dict[str, float]:
    """Each style's median ground speed (m/s) over the walks among ``clips`` (contents ``walk``, ``walk-turn-*``),
    from the smoothed root's per-frame displacement; a style without walks gets the walking path speed, 1.2 m/s."""
    speeds = {}
    for style in D.STYLES:
        per_clip = [float(np.median(np.linalg.norm(np.diff(c.features.root[:, :2], axis=0), axis=1))) * fps
                    for c in clips if c.style == style and c.content in CONTENT["walk"]]
        speeds[style] = float(np.median(per_clip)) if per_clip else SPEEDS["walk"]
    return speeds


def path_start_poses(run: Run, cfg, start: str, data_dir) -> tuple[str, np.ndarray | None]:
    """``(description, start poses)`` for :func:`_styles_rollout`: ``(7, tau, D)`` for ``start="style"``,
    ``(tau, D)`` for ``walk``, None for ``mean`` or a run saved without a start."""
    saved = run.start() if start != "mean" else None
    if saved is None:
        return "mean", None
    if start == "walk":
        return f"walk ({saved['clip']}, frame {saved['first_frame']})", saved["pose_vectors"]
    per_style = {s: run.start(s) for s in D.STYLES}
    if len({p["clip"] for p in per_style.values()}) == 1:  # a run saved without per-style starts
        found = style_starts(D.load_split("train", data_dir, cfg.features), cfg.model.tau)
        per_style = {s: found.get(s, saved) for s in D.STYLES}
    return ("each style's own walk (" + ", ".join(p["clip"] for p in per_style.values()) + ")",
            np.stack([per_style[s]["pose_vectors"] for s in D.STYLES]))


def evaluate_style(runs, out_dir, judge_dir, split: str = "test", data_dir=None, samples: int = 2, max_clips: int = 0,
                   seed: int = 0, temperature: float = DEFAULT_TEMPERATURE, path_names=("straight", "circle"),
                   path_frames: int = 200, start: str = "style", path_samples: int | None = None,
                   path_speed: str = "walk", style_strength: float | dict = 1.0) -> dict:
    """Score the style control of style-conditioned ``runs`` with the judge in ``judge_dir``; ``start`` (``style``,
    ``walk`` or ``mean``): where the path samples start; ``path_speed`` (``walk`` or ``style``): how fast each style
    walks the paths (the module's docstring); ``path_samples``: samples per style along each path (default
    ``samples``); ``style_strength``: each request's strength, one number or one per style
    (:func:`moglow_jax.synthesis.styles.style_strengths`)."""
    style_strength = style_strengths(style_strength)  # names a bad strength before anything is loaded
    if start not in ("style", "walk", "mean"):
        raise ValueError(f"evaluate_style: start must be 'style', 'walk' or 'mean', got {start!r}")
    if path_speed not in ("walk", "style"):
        raise ValueError(f"evaluate_style: path_speed must be 'walk' or 'style', got {path_speed!r}")
    judge = StyleJudge.load(judge_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for run in runs:
        cfg, params, normaliser = load_params(run)
        if not is_style_conditioned(cfg):
            raise ValueError(f"evaluate --judge: {run} is not style-conditioned (train with --set condition_on_style=true)")
        if not registry.spec(cfg.model_type).autoregressive:
            raise ValueError(f"evaluate --judge: {run} is a {cfg.model_type} model; style evaluation takes autoregressive models")
        m = cfg.model
        clips = [c for c in D.load_split(split, data_dir, cfg.features, max_clips=max_clips)
                 if c.style in D.STYLES and c.features.num_frames > m.tau + judge.cfg.window]
        if not clips:
            raise ValueError(f"evaluate --judge: no clips of the seven styles longer than {m.tau + judge.cfg.window} "
                             f"frames in the {split} split (raise --max-clips)")
        joints = list(clips[0].features.skeleton.pose_joints)
        toes = [joints.index(n) for n in ("Toes_L", "Toes_R")]
        real = judge.judge_clips([(c.features.poses, c.features.controls, c.style) for c in clips])
        generated = generate_along_clips(cfg, params, normaliser, clips, samples, seed, m.tau, temperature, style_strength)
        sampled = [(poses[s], c.features.controls[m.tau :], c.style)
                   for c, (poses, _) in zip(clips, generated) for s in range(samples)]
        along_controls = judge.judge_clips(sampled)
        worlds = {s: [] for s in D.STYLES}
        for c, (poses, _) in zip(clips, generated):
            worlds[c.style] += [place_poses(p, c.features.root[m.tau :]) for p in poses]
        along_paths = {}
        path_start, start_poses = path_start_poses(Run(run), cfg, start, data_dir)
        per_path = path_samples or samples
        rollout = _styles_rollout(cfg, params, per_path, temperature, seed, start_poses, style_strength)
        speeds = (style_walk_speeds(clips, cfg.fps) if path_speed == "style"
                  else {style: SPEEDS["walk"] for style in D.STYLES})
        path_worlds = {s: [] for s in D.STYLES}
        sampled_frames = slice(m.tau, path_frames + m.tau)  # not the start frames
        for route in path_names:
            made = [P.make_path(route, path_frames + m.tau + m.lookahead, cfg.fps, speeds[style], None,
                                cfg.root_sigma_s, cfg.heading_sigma_s) for style in D.STYLES]
            controls = np.stack([c for _, c in made])
            poses = rollout(normaliser, controls)
            judged = [(poses[i * per_path + s][m.tau :], controls[i, sampled_frames], style)
                      for i, style in enumerate(D.STYLES) for s in range(per_path)]
            along_paths[route] = judge.judge_clips(judged)
            for i, style in enumerate(D.STYLES):
                path_worlds[style] += [place_poses(poses[i * per_path + s][sampled_frames], made[i][0][sampled_frames])
                                       for s in range(per_path)]
        per_style = {}
        for style in D.STYLES:
            ceiling = _accuracy(real, style)
            on_controls = _accuracy(along_controls, style)
            on_paths = float(np.nanmean([_accuracy(j, style) for j in along_paths.values()]))
            per_style[style] = {
                "real_accuracy": ceiling, "sample_accuracy_controls": on_controls, "sample_accuracy_paths": on_paths,
                "ratio_controls": on_controls / ceiling if ceiling else float("nan"),
                "ratio_paths": on_paths / ceiling if ceiling else float("nan"),
                **(motion_metrics(worlds[style], cfg.fps, toes) if worlds[style] else {}),
                "paths": motion_metrics(path_worlds[style], cfg.fps, toes) if path_worlds[style] else {},
            }
        met = all(min(r["ratio_controls"], r["ratio_paths"]) >= TARGET_RATIO for r in per_style.values())
        row = {"run": Path(run).name, "split": split, "samples": samples, "path_samples": per_path,
               "temperature": temperature, "style_strength": style_strength,
               "clips": len(clips), "judge": str(judge_dir), "path_start": path_start,
               "path_speeds": speeds, "real": real,
               "along_controls": along_controls,
               "along_paths": along_paths, "per_style": per_style, "target_ratio": TARGET_RATIO, "target_met": met}
        rows.append(row)
        print(json.dumps({"run": row["run"], "real": real["accuracy"], "controls": along_controls["accuracy"],
                          "paths": {k: v["accuracy"] for k, v in along_paths.items()}, "target_met": met}), flush=True)
    summary = {"rows": rows, "styles": list(D.STYLES)}
    (out_dir / "style.json").write_text(json.dumps(summary, indent=1))
    (out_dir / "style.md").write_text(style_table(rows))
    return summary


def style_table(rows: list[dict]) -> str:
    lines = []
    for row in rows:
        lines += [f"### {row['run']} ({row['split']} split, {row['clips']} clips, {row['samples']} samples each, "
                  f"{row.get('path_samples', row['samples'])} per style along each path, "
                  f"temperature {row['temperature']}; paths from {row.get('path_start', 'mean')}"
                  + (", at " + ", ".join(f"{k} {v:.2f}" for k, v in row["path_speeds"].items()) + " m/s"
                     if "path_speeds" in row else "") + ")", "",
                  "| style | judge on real | on samples, clips' controls | on samples, paths | ratio (controls / paths) "
                  "| skating | stance | jerk | paths: stance | paths: skating |", "|---|---|---|---|---|---|---|---|---|---|"]
        for style, r in row["per_style"].items():
            lines.append(f"| {style} | {r['real_accuracy']:.2f} | {r['sample_accuracy_controls']:.2f} | "
                         f"{r['sample_accuracy_paths']:.2f} | {r['ratio_controls']:.2f} / {r['ratio_paths']:.2f} | "
                         f"{r.get('skate_fraction', float('nan')):.3f} | {r.get('stance_fraction', float('nan')):.3f} | "
                         f"{r.get('jerk_ms3', float('nan')):.0f} | "
                         f"{r.get('paths', {}).get('stance_fraction', float('nan')):.3f} | "
                         f"{r.get('paths', {}).get('skate_fraction', float('nan')):.3f} |")
        lines += ["", f"Overall: real {row['real']['accuracy']:.2f}, samples along controls "
                  f"{row['along_controls']['accuracy']:.2f}; target (every ratio >= {row['target_ratio']}): "
                  f"{'met' if row['target_met'] else 'not met'}.", ""]
    return "\n".join(lines)
