"""A live character: a trained MoGlow run stepped one frame at a time from a person's requests.

:class:`LiveModel` is what every character of a server shares (the run's parameters, their generation plan, and
one compiled step); :class:`Character` is one person's walker: its rollout state, random key, steering
(:mod:`.steering`), online foot locking (:mod:`.online_locking`), the last 10 s for the numbers on the page, and a
recording. Each frame is made as ``sample`` makes its frames: the model's streaming step
(:func:`moglow_jax.models.moglow.step` with the plan computed once), the pose put on the rig's bone lengths
(:func:`moglow_jax.data.bones.make_rigid`), placed on the root, and its feet locked (causally here).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from ..data import bones
from ..data.dataset import STYLES
from ..data.features import CONTACT_JOINTS, advance_root, place_poses
from ..evaluation import metrics
from ..models import moglow
from ..runs.run_dir import Run
from ..synthesis.generate import DEFAULT_TEMPERATURE, rigid_lengths
from ..synthesis.styles import style_vector
from .messages import MAX_TEMPERATURE
from .online_locking import OnlineFootLock
from .steering import Steering

#: Seconds of frames behind the numbers on the page (stance, skating).
STATS_WINDOW_S = 10.0
#: The speed the start walk is taken to move at (m/s): the smoothing's past, so the first frames do not jerk.
START_SPEED_MS = 1.2


class LiveError(ValueError):
    """A run that cannot be served live, or a request a character cannot take (the message says why)."""


def _step_fn(cfg):
    def one(params, plan, state, control, key, temperature):
        key, sub = jax.random.split(key)
        pose, state = moglow.step(cfg, params, state, control, sub, temperature, plan)
        return pose, state, key

    return jax.jit(one)


@dataclass
class LiveModel:
    """A trained MoGlow run made ready to step live (``Run`` spec: a directory, ``RUN@STEP`` or ``pretrained:NAME``)."""

    run: Run
    cfg: object
    params: object
    normaliser: object
    plan: object
    joints: list[str]
    parents: list[int]
    lengths: np.ndarray
    step: object = field(repr=False)
    name: str = ""  # the run as the user named it (pretrained:cpu, ~/runs/a@4500)

    @classmethod
    def load(cls, run_spec) -> LiveModel:
        run = Run(run_spec)
        cfg, params, normaliser = run.load()
        if cfg.model_type != "moglow":
            raise LiveError(f"{run.path}: a {cfg.model_type} run; live steering needs a MoGlow run (its streaming step)")
        joints, parents = run.skeleton()
        start = run.start()
        lengths = rigid_lengths(run, parents, None if start is None else start["pose_vectors"],
                                np.zeros((1, len(joints), 3)))
        # On the device once: host arrays would be copied to it again at every frame's step.
        params, plan = jax.device_put((params, moglow.generation_plan(cfg.model, params)))
        model = cls(run, cfg, params, normaliser, plan, list(joints), list(parents),
                    np.asarray(lengths, np.float64), _step_fn(cfg.model), str(run_spec))
        Character(model).advance()  # compiles the step before the first person connects
        return model

    @property
    def fps(self) -> float:
        return float(self.cfg.fps)

    @property
    def styled(self) -> bool:
        return bool(self.cfg.model.global_dim)


class Character:
    """One person's walker (module doc): :meth:`advance` makes the next frame."""

    def __init__(self, model: LiveModel, seed: int = 0, temperature: float = DEFAULT_TEMPERATURE):
        self.model, self.seed = model, int(seed)
        self.temperature = float(temperature)
        self.style = style_vector(None) if model.styled else None
        self.recording: dict[str, list] | None = None
        self.max_record_frames = int(600 * model.fps)
        self.legs = bones.leg_chains(model.joints)
        self.toes = [model.joints.index(n) for n in CONTACT_JOINTS if n.startswith("Toes") and n in model.joints]
        self.reset()

    # ------------------------------------------------------------------------------------------ requests

    def reset(self) -> None:
        """Back to the start: the run's walking start at the origin facing +Z, a fresh key, nothing recorded."""
        m, cfg = self.model, self.model.cfg.model
        self.steering = Steering(m.fps, m.cfg.root_sigma_s, m.cfg.heading_sigma_s, start_speed=START_SPEED_MS)
        start = m.run.start(self._start_style())
        dim = len(m.normaliser.pose_mean)
        x0 = np.zeros((1, cfg.tau, cfg.pose_dim), np.float32) if start is None else \
            m.normaliser.poses(np.asarray(start["pose_vectors"]).reshape(cfg.tau, dim))[None].astype(np.float32)
        walking = np.array([0.0, START_SPEED_MS / m.fps, 0.0])
        c0 = np.broadcast_to(m.normaliser.controls(walking).astype(np.float32), (1, cfg.tau + cfg.lookahead, cfg.control_dim))
        g = None if self.style is None else jnp.asarray(self.style[None])
        self.state = moglow.initial_state(cfg, jnp.asarray(x0), jnp.asarray(c0), g)
        self.key = jax.random.PRNGKey(self.seed)
        self.pending = deque([walking] * cfg.lookahead)  # controls the model has read ahead of its frames
        self.root = np.zeros(3)
        self.lock = OnlineFootLock(m.joints, m.parents, m.fps)
        self.frame = 0
        window = int(STATS_WINDOW_S * m.fps)
        self.recent = deque(maxlen=window)
        self.step_ms = deque(maxlen=window)
        self.recording = None

    def _start_style(self) -> str | None:
        return None if self.style is None else STYLES[int(np.argmax(self.style))]

    def set_temperature(self, value: float) -> None:
        value = float(value)
        if not (np.isfinite(value) and 0 <= value <= MAX_TEMPERATURE):
            raise LiveError(f"temperature must be a finite number in [0, {MAX_TEMPERATURE}], got {value}")
        self.temperature = value

    def set_style(self, request: str) -> None:
        """A style or a mixture (``elderly=0.5,youthful=0.5``) from the next frame on."""
        if self.style is None:
            raise LiveError(f"{self.model.run.path} was trained without style conditioning: it has no styles to pick")
        self.style = style_vector(request)
        self.state = self.state._replace(global_cond=jnp.asarray(self.style[None], self.state.global_cond.dtype))

    def start_recording(self) -> None:
        self.recording = {"world": [], "raw": [], "rigid": [], "root": [], "controls": [], "contacts": []}

    def stop_recording(self) -> dict | None:
        """What was recorded since :meth:`start_recording` as arrays (None when nothing was)."""
        rec, self.recording = self.recording, None
        if not rec or not rec["world"]:
            return None
        out = {k: np.array(v) for k, v in rec.items() if v and v[0] is not None}
        out.update(fps=self.model.fps, temperature=self.temperature, seed=self.seed)
        return out

    # ------------------------------------------------------------------------------------------ frames

    def advance(self) -> dict:
        """The next frame: ``positions`` ``(J, 3)`` (world, metres; rigid and foot-locked), ``root`` (x, z,
        heading), ``planted`` (the contact joints held now), ``prints`` (footprints left at this frame: x, z,
        contact joint) and the step's time in milliseconds."""
        m = self.model
        control = self.steering.next_control()
        self.pending.append(control)
        own = self.pending.popleft()  # this frame's control: the model read it lambda frames ago
        c = jnp.asarray(m.normaliser.controls(control)[None].astype(np.float32))
        t0 = time.perf_counter()
        pose, self.state, self.key = m.step(m.params, m.plan, self.state, c, self.key, self.temperature)
        pose = np.asarray(pose, np.float64)[0]  # waits for the step (indexing the host copy: no device op)
        step_ms = 1e3 * (time.perf_counter() - t0)
        local, contacts = m.normaliser.joints_and_contacts(pose)
        self.root = advance_root(self.root, own)
        rigid = bones.make_rigid(local[None], m.parents, m.lengths, self.legs)
        world = place_poses(rigid, self.root[None])[0]
        locked, started = self.lock(world, contacts)
        self.frame += 1
        self.recent.append(locked)
        self.step_ms.append(step_ms)
        if self.recording is not None and len(self.recording["world"]) < self.max_record_frames:
            for k, v in (("world", locked), ("raw", local), ("rigid", rigid[0]), ("root", self.root.copy()),
                         ("controls", own), ("contacts", contacts)):
                self.recording[k].append(v)
        prints = [(float(locked[self.lock.contact_index[k], 0]), float(locked[self.lock.contact_index[k], 2]), int(k))
                  for k in started if CONTACT_JOINTS[k].startswith("Toes")]
        return {"frame": self.frame, "positions": locked, "root": self.root.copy(), "planted": self.lock.on.copy(),
                "prints": prints, "step_ms": step_ms}

    def stats(self) -> dict:
        """The numbers on the page: the step time's median and 99th percentile (ms), and, over the last
        :data:`STATS_WINDOW_S` seconds, the share of frames with a toe planted and of contact frames that skate
        (:mod:`moglow_jax.evaluation.metrics`, as ``evaluate`` measures them)."""
        times = np.array(self.step_ms)
        out = {"step_ms_median": float(np.median(times)) if len(times) else None,
               "step_ms_p99": float(np.percentile(times, 99)) if len(times) else None,
               "stance": None, "skating": None, "window_s": len(self.recent) / self.model.fps}
        if len(self.recent) >= 2 and self.toes:
            world = np.array(self.recent)
            out["stance"] = metrics.stance_fraction(world, self.model.fps, self.toes)
            skate = metrics.foot_skating(world, self.model.fps, self.toes)["skate_fraction"]
            out["skating"] = None if not np.isfinite(skate) else skate
        return out
