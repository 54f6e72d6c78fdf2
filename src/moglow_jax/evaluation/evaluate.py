"""Evaluate runs on a split (or a folder of BVH files): held-out NLL and motion metrics, JSON and markdown.

NLL: windows of ``tau + T`` frames (``T = 64``, the fixed-length model's window; ``tau`` from the
MoGlow-type runs, 10 by default), hop ``T``; autoregressive models are scored on the last ``T`` frames
given the first ``tau``, the fixed-length model on the last ``T`` frames alone, so all score the same frames.
``nll_nats_per_dim`` is per dimension of the run's normalised features; ``nll_raw_nats_per_dim`` of the raw
features (:meth:`Normaliser.raw_nll`), the one to compare between runs made with different feature settings.
Bone lengths (``bone_dev_*``, :func:`moglow_jax.data.bones.stretch`): how far each motion's bones are off their own
median lengths, raw model output and real clips alike; the ``*_locked`` metrics are of what a user takes away, the
samples on the rig's bone lengths and foot-locked. Motion metrics: for every clip, each model generates along the
clip's own controls from its first ``tau`` real poses (the fixed-length model from the controls alone), ``samples``
times; the same metrics are computed on the real clip. The real row's diversity is the spread of real clips with
similar controls (:func:`metrics.similar_control_spread`), the ceiling a model's diversity should stay under.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..data import bones, folders
from ..data import dataset as D
from ..data import sampler as S
from ..data.features import Skeleton, place_poses
from ..models import registry
from ..runs.run_dir import Run, load_params
from ..synthesis.generate import DEFAULT_TEMPERATURE
from ..synthesis.styles import strengthen, style_strengths, style_vector
from . import metrics as M
from .likelihood import evaluate_windows

NLL_FRAMES = 64
#: The fewest generated frames a clip must give (after its ``tau`` frames of context) to be scored.
MIN_SCORED_FRAMES = 16
#: Piece length (frames) for the spread of real clips with similar controls (1.6 s at 20 fps: one gait cycle or more).
SPREAD_FRAMES = 32


def read_clips(split, data_dir, bvh_dir, settings, max_clips, skeleton=None, on_mismatch="stop"):
    """A split's clips, or (``bvh_dir``) a folder's files checked against ``skeleton`` (joint names, parents)."""
    if bvh_dir:
        joints, parents = skeleton
        expected = folders.ExpectedSkeleton(tuple(joints), tuple(parents))
        items = folders.read_folder(bvh_dir, expected, on_mismatch)
        clips = D.clips_from_bvhs(items, settings, Skeleton(tuple(joints)))
    else:
        return D.load_split(split, data_dir, settings, max_clips=max_clips)
    return D.spread(clips, max_clips)


def check_same_features(loaded) -> None:
    """Runs ``[(path, config, ...), ...]`` evaluated together must share their features."""
    first, cfg0 = loaded[0][0], loaded[0][1]
    for run, cfg, *_ in loaded[1:]:
        if cfg.features != cfg0.features:
            raise ValueError(f"evaluate: {run} was trained on other features than {first} "
                             f"({cfg.features} against {cfg0.features}); evaluate them separately")


def generate_along_clips(cfg, params, normaliser, clips, samples: int, seed: int, tau: int,
                         temperature: float = DEFAULT_TEMPERATURE,
                         style_strength: float | dict = 1.0) -> list[tuple]:
    """Per clip: local poses ``(S, F - tau, J, 3)`` for frames ``tau ..`` of the clip and their sampled contacts
    ``(S, F - tau, 4)`` (``None`` for a model without them).

    The autoregressive models roll out every clip's ``samples`` characters in one batch (one compiled rollout
    for the whole evaluation): controls after a clip's end repeat its last control, and, the rollout being
    causal, frames after the end never influence the frames kept. Their latents come from one key per seed.
    The fixed-length model samples each clip on its own (its windows see the whole clip's controls).
    A style-conditioned model is asked for each clip's own style (at ``style_strength``, one number or one per
    style, :func:`moglow_jax.synthesis.styles.style_strengths`)."""
    m, spec = cfg.model, registry.spec(cfg.model_type)
    xs = [normaliser.poses(c.features.pose_vectors()).astype(np.float32) for c in clips]
    cs = [normaliser.controls(c.features.controls).astype(np.float32) for c in clips]
    if not spec.autoregressive:
        outs = [spec.sample_long(m, params, jax.random.PRNGKey(seed + i), jnp.broadcast_to(c, (samples,) + c.shape),
                                 temperature)[:, tau:] for i, c in enumerate(cs)]
    else:
        longest = max(len(c) for c in cs)
        # Lookahead models see lambda controls past the last frame: the last control, repeated.
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], longest + m.lookahead - len(a), axis=0)], axis=0)
        controls = jnp.asarray(np.repeat(np.stack([pad(c) for c in cs]), samples, axis=0))
        x0 = jnp.asarray(np.repeat(np.stack([x[: m.tau] for x in xs]), samples, axis=0))
        n = longest - m.tau
        g = None
        if getattr(m, "global_dim", 0):
            strength = style_strengths(style_strength)
            vectors = [strengthen(style_vector(name), strength[name])
                       for name in (c.style if c.style in D.STYLES else "normal" for c in clips)]
            g = jnp.asarray(np.repeat(np.stack(vectors), samples, axis=0))
        rolled = registry.compiled_rollout(cfg.model_type, m)(params, jax.random.PRNGKey(seed), controls, x0, temperature,
                                                              n, g)
        rolled = np.asarray(rolled).reshape(len(clips), samples, n, -1)
        outs = [rolled[i, :, tau - m.tau : len(c) - m.tau] for i, c in enumerate(cs)]
    return [normaliser.joints_and_contacts(np.asarray(out, np.float64)) for out in outs]


def motion_metrics(worlds: list[np.ndarray], fps: float, toes, suffix: str = "") -> dict:
    """Skating, contact speed, stance fraction and jerk over clips ``[(F, J, 3), ...]`` (keys end in ``suffix``)."""
    sk = [M.foot_skating(w, fps, toes) for w in worlds]
    pairs = sum(s["contact_pairs"] for s in sk)
    frames = [len(w) - 1 for w in worlds]
    out = {
        "skate_fraction": float(sum(s["skate_fraction"] * s["contact_pairs"] for s in sk if s["contact_pairs"]) / max(pairs, 1)),
        "contact_speed_ms": (float(sum(s["contact_speed_ms"] * s["contact_pairs"] for s in sk if s["contact_pairs"]) / pairs)
                             if pairs else float("nan")),
        "stance_fraction": float(np.average([M.stance_fraction(w, fps, toes) for w in worlds], weights=frames)),
        "jerk_ms3": float(np.mean([M.jerk(w, fps) for w in worlds])),
    }
    return {k + suffix: v for k, v in out.items()}


NAN_MOTION = {k: float("nan") for k in ("skate_fraction", "contact_speed_ms", "stance_fraction", "jerk_ms3")}


def locked_metrics(worlds: list[np.ndarray], contacts: list, joints, fps: float, toes, parents=None,
                   lengths=None) -> dict:
    """The motion metrics of what a user takes away (``*_locked``): on the bone ``lengths`` (given with ``parents``;
    :func:`moglow_jax.data.bones.make_rigid`), then foot-locked; with the largest root shift and bone stretch that
    locking adds."""
    from ..synthesis.foot_locking import lock_feet

    if lengths is not None:
        worlds = [bones.make_rigid(w, parents, lengths, bones.leg_chains(joints)) for w in worlds]
    done = [lock_feet(w, joints, fps, c) for w, c in zip(worlds, contacts)]
    out = motion_metrics([d[0] for d in done], fps, toes, "_locked")
    out["root_shift_max_m"] = float(max(d[1]["root_shift_max_m"] for d in done))
    out["bone_stretch_max"] = float(max(d[1]["bone_stretch_max"] for d in done))
    return out


def evaluate_runs(runs, out_dir, split="test", data_dir=None, bvh_dir=None, samples=3, max_clips=0, seed=0,
                  temperature: float | None = None, on_mismatch: str = "stop", lock: bool = True) -> dict:
    """``temperature`` (default :data:`~moglow_jax.synthesis.generate.DEFAULT_TEMPERATURE`) scales every sampled latent
    (MoGlow, the fixed-length model and the Gaussian LSTM); the deterministic LSTM ignores it. ``bvh_dir``: a
    folder of the user's BVH files instead of a split, each checked against the runs' skeleton
    (:mod:`moglow_jax.data.folders`); ``on_mismatch``: ``stop`` at a file that does not fit, or ``skip`` it with
    a warning. Clips too short to score are named in ``left_out`` (and warned about). ``lock``: also the metrics
    after foot locking (``*_locked``)."""
    given, temperature = temperature, DEFAULT_TEMPERATURE if temperature is None else temperature
    if not (math.isfinite(temperature) and temperature >= 0):
        raise ValueError(f"evaluate: temperature must be a finite number >= 0, got {temperature}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    loaded = [(Path(r), *load_params(r)) for r in runs]
    cfg0 = loaded[0][1]
    check_same_features(loaded)
    settings = cfg0.features
    skeleton = Run(loaded[0][0]).skeleton() if bvh_dir else None
    clips = read_clips(split, data_dir, bvh_dir, settings, max_clips, skeleton, on_mismatch)
    tau = max([getattr(c.model, "tau", 0) for _, c, _, _ in loaded] + [0]) or 10
    # Frames before the scored ones that the most demanding run needs (tau + lookahead for MoGlow).
    context = max([tau] + [registry.spec(c.model_type).context_frames(c.model) for _, c, _, _ in loaded])
    joints = list(clips[0].features.skeleton.pose_joints)
    parents = Run(loaded[0][0]).skeleton()[1]
    toes = [joints.index(n) for n in ("Toes_L", "Toes_R")]
    long_clips = [c for c in clips if c.features.num_frames >= tau + MIN_SCORED_FRAMES]
    left_out = [{"file": c.name, "why": f"{c.features.num_frames} frames at {cfg0.fps:g} fps; the motion metrics need "
                 f"at least {tau + MIN_SCORED_FRAMES} (tau = {tau} frames of context and {MIN_SCORED_FRAMES} "
                 f"generated)"} for c in clips if c.features.num_frames < tau + MIN_SCORED_FRAMES]
    for item in left_out:
        warnings.warn(f"evaluate: left out {item['file']}: {item['why']}", stacklevel=2)
    if not long_clips:
        raise ValueError(f"evaluate: no clip is long enough to score ({len(left_out)} left out: {left_out[:3]})")
    real_worlds = [place_poses(c.features.poses[tau:], c.features.root[tau:]) for c in long_clips]
    # The real row's "diversity" is the spread of real clips with similar controls (the ceiling for a model's).
    parts = [[getattr(c.features, k)[tau:] for c in long_clips] for k in ("poses", "root", "controls")]
    spread = M.similar_control_spread(*parts, place_poses, SPREAD_FRAMES, max(samples, 2))
    table = {"real data": {**motion_metrics(real_worlds, cfg0.fps, toes), **bones.stretch(real_worlds, parents),
                           "nll_nats_per_dim": None, "bits_per_frame": None,
                           "nll_raw_nats_per_dim": None, "diversity_m": spread["spread_m"],
                           "similar_control_distance": spread["control_distance"], "frechet_kinetic": None}}
    real_feats = np.stack([M.kinetic_features(w, cfg0.fps) for w in real_worlds])
    for run, cfg, params, normaliser in loaded:
        name = f"{cfg.model_type} ({run.name})"
        spec = registry.spec(cfg.model_type)
        row = {}
        if not spec.stochastic and given is not None:
            row["ignored"] = [f"temperature {temperature:g}: {cfg.model_type} is deterministic"]
            warnings.warn(f"evaluate: {name} ignores the temperature {temperature:g} (deterministic)", stacklevel=2)
        windows = S.all_windows(clips, normaliser, context + NLL_FRAMES)
        if spec.eval_nll is not None:
            skip = context - spec.context_frames(cfg.model)  # every model scores the same last NLL_FRAMES frames
            windows = {k: (v[:, skip:] if k in ("poses", "controls") else v) for k, v in windows.items()}
            nll = evaluate_windows(cfg, params, windows)
            row["nll_nats_per_dim"] = nll
            row["bits_per_frame"] = nll * cfg.model.pose_dim / math.log(2)
            row["nll_raw_nats_per_dim"] = normaliser.raw_nll(nll)
        else:
            row["nll_nats_per_dim"] = row["bits_per_frame"] = row["nll_raw_nats_per_dim"] = None
        row["nll_windows"] = int(len(windows["poses"]))
        gen_worlds, gen_contacts, divs, nonfinite = [], [], [], 0
        generated = generate_along_clips(cfg, params, normaliser, long_clips, samples, seed, tau, temperature)
        for clip, (poses, contacts) in zip(long_clips, generated):
            worlds = np.stack([place_poses(p, clip.features.root[tau:]) for p in poses])
            # A diverged sample (inf or NaN joints) is counted and left out of the motion metrics, which
            # would otherwise all be NaN; the count is reported next to them.
            finite = np.isfinite(worlds).all(axis=(1, 2, 3))
            nonfinite += int((~finite).sum())
            if finite.any():
                gen_worlds.append(worlds[finite][0])
                gen_contacts.append(None if contacts is None else contacts[finite][0])
                divs.append(M.diversity(worlds[finite]))
        row["nonfinite_samples"] = nonfinite
        row["samples_total"] = samples * len(long_clips)
        row.update(motion_metrics(gen_worlds, cfg.fps, toes) if gen_worlds else NAN_MOTION)
        if gen_worlds:
            row.update(bones.stretch(gen_worlds, parents))
        if gen_worlds and lock:
            lengths = Run(run).bone_lengths()
            row.update(locked_metrics(gen_worlds, gen_contacts, joints, cfg.fps, toes, parents,
                                      bones.reference_lengths(real_worlds[0], parents) if lengths is None else lengths))
        row["diversity_m"] = float(np.nanmean(divs)) if samples > 1 and divs else float("nan")
        row["frechet_kinetic"] = (M.frechet_distance(real_feats, np.stack([M.kinetic_features(w, cfg.fps) for w in gen_worlds]))
                                  if gen_worlds else float("nan"))
        table[name] = row
    summary = {"split": bvh_dir or split, "clips": len(long_clips), "samples_per_clip": samples, "temperature": temperature,
               "table": table, "left_out": left_out,
               "thresholds": {"contact_height_m": M.CONTACT_HEIGHT_M, "skate_speed_ms": M.SKATE_SPEED_MS}}
    (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2))
    _report(out_dir, summary)
    return {"summary": summary}


def _fmt(v, digits=3):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def _report(out_dir: Path, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [("nll_nats_per_dim", "NLL (nats/dim)"), ("bits_per_frame", "bits/frame"),
            ("nll_raw_nats_per_dim", "NLL, raw features (nats/dim)"), ("skate_fraction", "skating fraction"),
            ("contact_speed_ms", "contact speed (m/s)"), ("jerk_ms3", "jerk (m/s³)"), ("diversity_m", "diversity (m)"),
            ("frechet_kinetic", "Fréchet kinetic"), ("stance_fraction", "stance fraction"),
            ("skate_fraction_locked", "skating, locked"), ("contact_speed_ms_locked", "contact speed, locked"),
            ("root_shift_max_m", "root shift (m)"), ("bone_dev_p99_m", "bone length p99 (m)"),
            ("bone_dev_max_m", "bone length max (m)"), ("bone_stretched_frames", f"frames with a bone > {bones.STRETCH_M} m off")]
    lines = [f"# Evaluation on {summary['split']} ({summary['clips']} clips, {summary['samples_per_clip']} samples each, "
             f"temperature {summary.get('temperature', 1.0)})", "",
             "| model | " + " | ".join(c[1] for c in cols) + " | non-finite samples |", "|---" * (len(cols) + 2) + "|"]
    for name, row in summary["table"].items():
        bad = f"{row['nonfinite_samples']} / {row['samples_total']}" if "samples_total" in row else "–"
        lines.append(f"| {name} | " + " | ".join(_fmt(row.get(k), 1 if k == "bits_per_frame" else 3) for k,
                                                 _ in cols) + f" | {bad} |")
    t = summary["thresholds"]
    if summary.get("left_out"):
        lines += ["", "Left out: " + "; ".join(f"{x['file']} ({x['why']})" for x in summary["left_out"])]
    lines += ["", f"Foot contact: toe height < {t['contact_height_m']} m in consecutive frames; skating: horizontal toe speed > "
              f"{t['skate_speed_ms']} m/s. See `moglow_jax/evaluation/metrics.py` for every definition.", "",
              "![metrics](metrics.png)"]
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
    names = list(summary["table"])
    for ax, (k, label) in zip(axes, [cols[2], cols[4], cols[5], cols[6]]):
        vals = [summary["table"][n].get(k) or 0.0 for n in names]
        ax.bar(range(len(names)), [0 if (isinstance(v, float) and math.isnan(v)) else v for v in vals])
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=7)
        ax.set_title(label, fontsize=9)
    fig.tight_layout()
    fig.savefig(out_dir / "metrics.png", dpi=100)
    plt.close(fig)
