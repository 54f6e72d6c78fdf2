"""Live steering: a person's requests turned into MoGlow's per-frame controls, one frame at a time, causally.

Two kinds of request, each ending in the controls ``(lateral, forward, dtheta)`` per frame of
:func:`~moglow_jax.data.features.controls_from_root`:

* **Steer** (keys, gamepad): a commanded forward speed ``v`` (m/s) and turn rate ``w`` (rad/s, positive turns the
  character to its left: towards +X when it faces +Z). The command is held until the next one; its frames are
  smoothed with the Gaussians the data's and the drawn paths' root is smoothed with (standard deviations
  ``root_sigma_s`` on the speed, ``heading_sigma_s`` on the turn, :func:`~moglow_jax.synthesis.paths.smooth_root`),
  made causal: the kernel's half over the past, ``g_k = exp(-k^2 / 2 sigma^2)`` for ``k = 0 .. ceil(3 sigma)``
  frames back, normalised. A held command is reproduced exactly; a change becomes a ramp that starts at once.
* **Path** (drawn on the ground): waypoints ``(P, 2)`` in metres and a speed. The whole path is known when it
  arrives, so it is turned into a root trajectory exactly as a drawn path is for ``sample``
  (:func:`~moglow_jax.synthesis.paths.path_to_root`, then :func:`~moglow_jax.synthesis.paths.smooth_root`), starting
  at the character's root and heading (the smoothing keeps a path's first frame, so the walk joins the path
  smoothly and nothing already delivered changes). The speed ramps from the current one to the requested one over
  :data:`RAMP_S`; at the path's end the character stops, and a steer request cancels the path.

Nothing here looks ahead of the person: a control depends only on requests made up to its frame. A model with
look-ahead ``lambda`` reads the control ``lambda`` frames before it generates that frame (:class:`Character`
holds them), its own look-ahead and no more.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..data.features import advance_root, controls_from_root
from ..synthesis.paths import path_to_root, smooth_root

#: Seconds over which a drawn path's speed ramps from the current speed to the requested one.
RAMP_S = 0.5
#: The most points a drawn path may have, and the speeds and turn rates a request may ask for.
MAX_PATH_POINTS = 2000
MAX_SPEED_MS = 4.0
MAX_TURN_RAD_S = 3.0


def causal_weights(sigma_frames: float) -> np.ndarray:
    """``(K + 1,)`` weights of the current frame and the ``K = ceil(3 sigma)`` before it (newest first), summing to 1;
    ``[1.]`` for ``sigma_frames <= 0`` (no smoothing)."""
    if sigma_frames <= 0:
        return np.ones(1)
    k = np.arange(int(np.ceil(3 * sigma_frames)) + 1)
    g = np.exp(-0.5 * (k / sigma_frames) ** 2)
    return g / g.sum()


class Steering:
    """Controls for one live character at ``fps``, from steer and path requests (module doc).

    ``start_root`` ``(3,)``: where the character stands (x, z, heading); ``start_speed``: the speed its first
    frames already move at (the smoothing's past is filled with it, so a start from a walk does not jerk).
    """

    def __init__(self, fps: float, root_sigma_s: float = 0.2, heading_sigma_s: float = 0.2,
                 start_root=(0.0, 0.0, 0.0), start_speed: float = 0.0):
        if not fps > 0:
            raise ValueError(f"steering: fps must be > 0, got {fps}")
        self.fps = float(fps)
        self.root_sigma_s, self.heading_sigma_s = float(root_sigma_s), float(heading_sigma_s)
        self._speed_w = causal_weights(self.root_sigma_s * self.fps)
        self._turn_w = causal_weights(self.heading_sigma_s * self.fps)
        keep = max(len(self._speed_w), len(self._turn_w))
        self._commands = deque([(float(start_speed), 0.0)] * keep, maxlen=keep)  # newest last
        self.command = (0.0, 0.0)
        # Roots of the frames delivered so far (the path smoothing's past), newest last.
        pad = int(np.ceil(3 * max(self.root_sigma_s, self.heading_sigma_s) * self.fps)) + 1
        self._roots = deque(maxlen=max(pad, 2))
        self.root = np.asarray(start_root, np.float64).copy()
        self._roots.append(self.root.copy())
        self._path_controls: np.ndarray | None = None
        self._path_index = 0

    # ------------------------------------------------------------------------------------------ requests

    def steer(self, speed: float, turn: float) -> None:
        """Hold forward speed ``speed`` (m/s, >= 0) and turn rate ``turn`` (rad/s, positive: left) from the next
        frame on; cancels a path."""
        speed, turn = float(speed), float(turn)
        if not (np.isfinite(speed) and np.isfinite(turn)) or not 0 <= speed <= MAX_SPEED_MS or abs(turn) > MAX_TURN_RAD_S:
            raise ValueError(f"steer: speed must be in [0, {MAX_SPEED_MS}] m/s and turn in [-{MAX_TURN_RAD_S}, "
                             f"{MAX_TURN_RAD_S}] rad/s, got speed {speed}, turn {turn}")
        if self._path_controls is not None:
            self._end_path()
        self.command = (speed, turn)

    def follow(self, points, speed: float) -> None:
        """Walk the polyline ``points`` ``(P, 2)`` (ground x, z in metres) at ``speed`` m/s from where the character
        stands, then stop."""
        points = np.asarray(points, np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or not 1 <= len(points) <= MAX_PATH_POINTS:
            raise ValueError(f"path: points must have shape (P, 2) with 1 <= P <= {MAX_PATH_POINTS}, got {points.shape}")
        if not np.all(np.isfinite(points)) or not np.isfinite(speed) or not 0 < speed <= MAX_SPEED_MS:
            raise ValueError(f"path: points must be finite and speed in (0, {MAX_SPEED_MS}] m/s, got speed {speed}")
        points = np.concatenate([self.root[None, :2], points])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
        points = points[keep]
        if len(points) < 2:
            raise ValueError("path: the points must lead somewhere other than where the character stands")
        length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
        now = self.current_speed()
        ramp = max(1, int(round(RAMP_S * self.fps)))
        frames = int(np.ceil(length / speed * self.fps)) + ramp + int(np.ceil(6 * self.root_sigma_s * self.fps)) + 2
        speeds = np.full(frames, float(speed))
        speeds[:ramp] = np.linspace(now, speed, ramp + 1)[1:]
        path_root = path_to_root(points, np.concatenate([[0.0], speeds]), self.fps)
        path_root[:, 2] += np.round((self.root[2] - path_root[0, 2]) / (2 * np.pi)) * 2 * np.pi  # the same turn count
        path_root[0, 2] = self.root[2]  # it starts as the character stands: smoothing keeps the first frame
        smoothed = smooth_root(path_root, self.fps, self.root_sigma_s, self.heading_sigma_s)
        self._path_controls = controls_from_root(smoothed)[1:]
        self._path_index = 0

    # ------------------------------------------------------------------------------------------ frames

    def next_control(self) -> np.ndarray:
        """The control ``(3,)`` of the next frame; the root advances by it."""
        if self._path_controls is not None:
            c = self._path_controls[self._path_index]
            self._path_index += 1
            if self._path_index >= len(self._path_controls):
                self._end_path(stop=True)
        else:
            self._commands.append(self.command)
            recent = np.array(self._commands)[::-1]  # newest first
            v = float(self._speed_w @ recent[: len(self._speed_w), 0])
            w = float(self._turn_w @ recent[: len(self._turn_w), 1])
            c = np.array([0.0, v / self.fps, w / self.fps])
        self._advance_root(c)
        return np.asarray(c, np.float64)

    def _advance_root(self, c) -> None:
        self.root = advance_root(self.root, c)
        self._roots.append(self.root.copy())

    def _end_path(self, stop: bool = False) -> None:
        """Back to steering; the smoothing's past is what the path delivered, so the change is smooth."""
        roots = np.array(self._roots)
        d = controls_from_root(roots) if len(roots) > 1 else np.zeros((1, 3))
        for v, w in zip(d[:, 1] * self.fps, d[:, 2] * self.fps):
            self._commands.append((float(v), float(w)))
        self._path_controls = None
        if stop:
            self.command = (0.0, 0.0)

    def current_speed(self) -> float:
        """The speed the character moves at now (m/s, along its heading), from the last two roots."""
        if len(self._roots) < 2:
            return float(self._commands[-1][0])
        d = controls_from_root(np.array(list(self._roots)[-2:]))
        return float(max(d[-1, 1] * self.fps, 0.0))

    @property
    def following(self) -> bool:
        return self._path_controls is not None

    def ahead(self, seconds: float = 3.0, every: int = 2) -> np.ndarray:
        """``(N, 2)`` ground points where the character is headed: the rest of a drawn path, or the held command's
        arc over the next ``seconds``."""
        if self._path_controls is not None:
            rest = self._path_controls[self._path_index:]
        else:
            v, w = self.command
            rest = np.tile([0.0, v / self.fps, w / self.fps], (int(seconds * self.fps), 1))
        root, out = self.root.copy(), [self.root[:2].copy()]
        for i, c in enumerate(rest):
            root = advance_root(root, c)
            if i % every == every - 1:
                out.append(root[:2].copy())
        return np.array(out)
