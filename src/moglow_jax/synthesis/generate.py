"""Generate motion from a trained run along a control path, and write it out (npz, GIF/MP4, PNG, BVH).

Autoregressive models (MoGlow, the LSTM baselines): the first ``tau`` frames are the start, placed at the path's
start with the path's first controls: by default ``tau`` frames of a real training walk saved with the run
(``start.json``; a model seeded with real walking steps from the first frame, where the mean pose, a figure that
never occurs in walking, takes seconds to settle into a gait), or the mean pose (``start="mean"``, and runs saved
without a start); the recurrent state starts at zero. The fixed-length model samples consecutive windows from the
controls alone (``sample_long``).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..data import bones
from ..data.dataset import STYLES
from ..data.features import place_poses, split_pose_vectors
from ..models import registry
from ..runs.run_dir import Run
from . import paths, render
from .styles import check_strength, strengthen, style_vector

#: The sampling temperature of ``sample``, ``evaluate`` and the demo: chosen on the validation split by the
#: naturalness judge (experiments/naturalness/README.md: the judge tells every temperature's samples from capture,
#: and its per-joint table is nearest to capture at 0.3 for both the ``cpu`` and the ``demo`` preset).
DEFAULT_TEMPERATURE = 0.3


def generate_poses(cfg, params, normaliser, controls_world: np.ndarray, num_samples: int, temperature: float, seed: int,
                   style=None, start_poses: np.ndarray | None = None,
                   style_strength: float = 1.0) -> tuple[np.ndarray, np.ndarray | None]:
    """Local poses ``(samples, F, J, 3)`` in metres for per-frame controls ``(F, 3)`` (world units), and the
    sampled foot contacts ``(samples, F, 4)`` in {0, 1} (``None`` for a model without them).

    ``style`` (style-conditioned runs): a request for :func:`.styles.style_vector` (``elderly``,
    ``elderly=0.5,youthful=0.5``; None: ``normal``), or a ``(7,)`` vector of weights; ``style_strength``: how far it
    is pushed from the even mixture (:func:`.styles.strengthen`; 1: as given).

    Autoregressive models: frames ``0 .. tau-1`` are the initial state, ``start_poses`` ``(tau, D)`` (pose vectors in
    the data's units, as in ``start.json``) or the mean pose (None); the model generates the rest.
    """
    m, spec = cfg.model, registry.spec(cfg.model_type)
    f = controls_world.shape[0]
    c = np.broadcast_to(normaliser.controls(controls_world).astype(np.float32), (num_samples, f, m.control_dim))
    key = jax.random.PRNGKey(seed)
    if not spec.autoregressive:
        x = np.asarray(spec.sample_long(m, params, key, jnp.asarray(c), temperature))
    else:
        n = f - m.tau - m.lookahead
        if n < 1:
            raise ValueError(f"need more than tau + lookahead = {m.tau + m.lookahead} frames of controls, got {f}")
        if start_poses is None:
            x0 = np.zeros((num_samples, m.tau, m.pose_dim), np.float32)
        else:
            start_poses = np.asarray(start_poses)
            expected = (m.tau, np.shape(normaliser.pose_mean)[-1])
            if start_poses.shape != expected:
                raise ValueError(f"start poses (a run's start.json): expected shape {expected} (tau frames of pose "
                                 f"vectors), got {start_poses.shape}")
            x0 = np.broadcast_to(normaliser.poses(start_poses).astype(np.float32), (num_samples, m.tau, m.pose_dim))
        g = None
        if m.global_dim:
            vector = style_vector(style) if style is None or isinstance(style, str) else np.asarray(style, np.float32)
            vector = strengthen(vector, style_strength)
            if vector.shape != (m.global_dim,):
                raise ValueError(f"style: the run takes {m.global_dim} global conditioning values (one per style of "
                                 f"{list(STYLES)}), got a vector of shape {vector.shape}")
            g = np.repeat(vector[None], num_samples, axis=0)
        rollout = registry.compiled_rollout(cfg.model_type, m)
        z = np.asarray(rollout(params, key, jnp.asarray(c), jnp.asarray(x0), temperature, n, g))
        x = np.concatenate([x0, z], axis=1)[:, :f]
    return normaliser.joints_and_contacts(x.astype(np.float64))


def rigid_lengths(run: Run, parents, start_poses: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
    """The bone lengths samples are put on: the run's rig's (those of its BVH files), else the median lengths of its
    saved start (real frames), else the samples' own median lengths."""
    lengths = run.bone_lengths()
    if lengths is not None:
        return lengths
    if start_poses is not None:
        return bones.reference_lengths(split_pose_vectors(start_poses, start_poses.shape[-1] - 3 * len(parents))[0], parents)
    return bones.reference_lengths(poses, parents)


def ignored_requests(run: Run, cfg, styled: bool, style, style_strength: float, temperature: float,
                     start: str | None) -> list[str]:
    """What :func:`generate` was asked for that the run ignores (each also warned about); an error for a style
    request to a run trained without style."""
    import warnings

    if not styled and (style is not None or style_strength != 1.0):
        given = "--style" if style is not None else "--style-strength"
        raise ValueError(f"{given}: {run.path} was trained without style conditioning, so it cannot be asked for a "
                         f"style (train a run with --set condition_on_style=true)")
    spec = registry.spec(cfg.model_type)
    ignored = []
    if not spec.stochastic and temperature is not None:
        ignored.append(f"temperature {temperature:g}: {cfg.model_type} is deterministic, its samples do not depend on it")
    if start is not None and not spec.autoregressive:
        ignored.append(f"start {start}: the {cfg.model_type} model samples its windows from the controls alone")
    elif start == "walk" and run.start() is None:
        ignored.append(f"start walk: {run.path} has no start.json (trained before runs kept a walking start); "
                       f"started from the mean pose")
    for note in ignored:
        warnings.warn(f"sample: ignored {note}", stacklevel=3)
    return ignored


def lock_samples(world: np.ndarray, joints, fps: float, contacts: np.ndarray | None) -> tuple[np.ndarray, list[dict]]:
    """Every sample ``(S, F, J, 3)`` foot-locked (:mod:`moglow_jax.synthesis.foot_locking`) with its own contacts
    ``(S, F, 4)`` (``None``: found in the positions), and the per-sample reports."""
    from .foot_locking import lock_feet

    out = [lock_feet(w, joints, fps, None if contacts is None else contacts[i]) for i, w in enumerate(world)]
    return np.stack([o[0] for o in out]), [o[1] for o in out]


def start_style(request) -> str:
    """The style a request's samples start from: its largest weight (``normal`` for None; ties: the first in
    ``STYLES``)."""
    return STYLES[int(np.argmax(style_vector(request)))]


def generate(run_dir, out_dir, path: str = "figure-eight", num_frames: int = 600, temperature: float | None = None,
             num_samples: int = 1, seed: int = 0, speed: float = 1.2, csv_file: str | None = None,
             render_frames: int = 300, style: str | None = None, bvh: bool = False, bvh_fps: float | None = None,
             foot_locking: bool = True, start: str | None = None, style_strength: float = 1.0) -> dict:
    """Sample along a path; ``bvh``: also one BVH file per sample on the run's rig (``rig.json``), at
    ``bvh_fps`` (default the capture's rate). ``foot_locking``: the renders and BVH files show the foot-locked
    motion (``world_positions_locked`` in ``samples.npz``; ``world_positions`` are the samples on the rig's bone
    lengths, :func:`rigid_lengths`, and ``world_positions_raw`` the model's own output). ``start``:
    ``walk`` (the run's real walking start, ``start.json``; a style-conditioned run's samples start from a walk of
    the request's largest style where the run saved one per style) or ``mean`` (the mean pose); a run saved
    without a start starts from the mean pose, and the summary says which was used. ``style_strength``: how far the
    style request is pushed from the even mixture of the styles (:func:`.styles.strengthen`).

    A request the run cannot honour is refused (``style`` or ``style_strength`` for a run trained without style
    conditioning), or, where ignoring it is the documented behaviour, warned about and listed in the summary's
    ``ignored`` (a temperature for a deterministic model, ``start`` for the fixed-length model, ``start="walk"``
    for a run saved without a start); ``start=None`` is ``walk`` where the run has one, without a warning."""
    if start not in (None, "walk", "mean"):
        raise ValueError(f"start must be 'walk' or 'mean', got {start!r}")
    check_strength(style_strength)
    run = Run(run_dir)
    cfg, params, normaliser = run.load()
    autoregressive = registry.spec(cfg.model_type).autoregressive
    styled = bool(getattr(cfg, "condition_on_style", False))
    ignored = ignored_requests(run, cfg, styled, style, style_strength, temperature, start)
    temperature = DEFAULT_TEMPERATURE if temperature is None else temperature
    start = start or "walk"
    saved = run.start(start_style(style) if styled else None) if start == "walk" and autoregressive else None
    if not autoregressive:
        started = None  # the fixed-length model samples windows from the controls alone
    elif saved is not None:
        started = f"{saved['clip']}, frames {saved['first_frame']}-{saved['first_frame'] + len(saved['pose_vectors']) - 1}"
    else:
        started = "the mean pose" + (f" ({run.path} has no start.json: trained before runs kept a walking start)"
                                     if start == "walk" else "")
    rig = run.rig() if bvh else None  # before sampling: a run without a rig fails at once
    joints, parents = run.skeleton()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    total = num_frames + registry.spec(cfg.model_type).context_frames(cfg.model)
    root, controls = paths.make_path(path, total, cfg.fps, speed, csv_file, cfg.root_sigma_s, cfg.heading_sigma_s)
    raw_poses, contacts = generate_poses(cfg, params, normaliser, controls, num_samples, temperature, seed, style,
                                         None if saved is None else saved["pose_vectors"], style_strength)
    root = root[: raw_poses.shape[1]]  # a lookahead model reads controls past its last generated frame
    # The model outputs joint positions, whose bones stretch: everything written out is on the rig's bone lengths
    # (the raw output is kept as world_positions_raw).
    lengths = rigid_lengths(run, parents, None if saved is None else saved["pose_vectors"], raw_poses)
    poses = bones.make_rigid(raw_poses, parents, lengths, bones.leg_chains(joints))
    raw_world = np.stack([place_poses(p, root) for p in raw_poses])
    world = np.stack([place_poses(p, root) for p in poses])
    extra = {"rig_json": json.dumps(rig.to_dict())} if rig is not None else {}
    if contacts is not None:
        extra["contacts"] = contacts
    shown, locking = world, None
    if foot_locking:
        shown, locking = lock_samples(world, joints, cfg.fps, contacts)
        extra["world_positions_locked"] = shown
    np.savez(out_dir / "samples.npz", world_positions=world, local_poses=poses, world_positions_raw=raw_world,
             local_poses_raw=raw_poses, bone_lengths=lengths, root=root, controls=controls, fps=cfg.fps,
             joints=np.array(joints), parents=np.array(parents), temperature=temperature, seed=seed, **extra)
    feet = render.planted_feet(shown[0], joints, cfg.fps, None if contacts is None else contacts[0])
    files = [] if render_frames <= 0 else render.render_animation(shown[0], parents, root[:, :2], out_dir / "sample",
                                                                   cfg.fps, max_frames=render_frames, footprints=feet)
    files.append(render.render_still(shown[0], parents, root[:, :2], out_dir / "sample.png", footprints=feet))
    summary = {"npz": str(out_dir / "samples.npz"), "renders": [str(f) for f in files], "frames": int(world.shape[1]),
               "samples": num_samples, "path": csv_file or path, "temperature": temperature, "start": started,
               "foot_locking": locking, "ignored": ignored,
               "bones": {"raw": bones.stretch(raw_world, parents, lengths), "written": bones.stretch(shown, parents, lengths)},
               **({"style": style or "normal", "style_strength": style_strength} if styled else {})}
    if rig is not None:
        from .bvh_export import export_samples

        exported = export_samples(shown, cfg.fps, rig, out_dir, bvh_fps)
        summary["bvh"] = {"files": exported["files"], "fps": exported["fps"],
                          "fits": [{k: v for k, v in f.items() if k != "bones"} for f in exported["fits"]]}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
