"""Control paths: where the character should go, turned into MoGlow's per-frame controls.

Path-to-control function (:func:`path_to_root`): a path is a polyline of ground points ``(x, z)`` in metres
and a speed profile in m/s. The root advances along the path by ``speed(t) / fps`` metres per frame
(arc length, linear interpolation between points); its heading is the direction of travel
(``theta = atan2(dx, dz)``, the convention of :mod:`moglow_jax.data.features`), kept from the last moving
frame while the speed is zero. The controls are then :func:`~moglow_jax.data.features.controls_from_root`
of that root trajectory, so a path reproduces exactly under integration.

The root is then smoothed as the data's is (:func:`smooth_root`: Gaussians of standard deviation ``root_sigma_s``
on the ground track and ``heading_sigma_s`` on the heading, 0.2 s by default), so a user's path gives controls of
the kind the model was trained on: corners of a polyline become arcs, and starts and stops become ramps.
"""

from __future__ import annotations

import csv

import numpy as np

from ..data.features import controls_from_root, gaussian_smooth, reflect_ends


def _resample_polyline(points: np.ndarray, distances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    d = np.clip(distances, 0.0, cum[-1])
    x = np.interp(d, cum, points[:, 0])
    z = np.interp(d, cum, points[:, 1])
    return np.stack([x, z], axis=-1), cum[-1]


def path_to_root(points: np.ndarray, speeds: np.ndarray, fps: float, closed: bool = False) -> np.ndarray:
    """Root trajectory ``(F, 3)`` (x, z, theta) along ``points (P, 2)`` with per-frame ``speeds (F,)``.

    A closed path is traversed repeatedly; an open one stops at its end.
    """
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ValueError(f"a path needs at least 2 points of shape (P, 2), got {points.shape}")
    if closed:
        points = np.concatenate([points, points[:1]])
    speeds = np.asarray(speeds, float)
    if np.any(speeds < 0) or not np.all(np.isfinite(speeds)):
        raise ValueError("speeds must be finite and >= 0")
    dist = np.concatenate([[0.0], np.cumsum(speeds[1:] / fps)])
    length = np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))
    if closed:
        dist = np.mod(dist, length)
    xz, _ = _resample_polyline(points, dist)
    # Heading from the direction of travel (one sample ahead), held while standing still.
    ahead, _ = _resample_polyline(points, np.mod(dist + 0.05, length) if closed else dist + 0.05)
    d = ahead - xz
    theta = np.zeros(len(xz))
    last = np.arctan2(points[1, 0] - points[0, 0], points[1, 1] - points[0, 1])
    for i in range(len(xz)):
        if np.hypot(*d[i]) > 1e-9 and (speeds[i] > 0 or i == 0):
            last = np.arctan2(d[i, 0], d[i, 1])
        theta[i] = last
    theta = np.unwrap(theta)
    return np.stack([xz[:, 0], xz[:, 1], theta], axis=-1)


def straight(num_frames: int, fps: float, speed: float = 1.2) -> np.ndarray:
    return path_to_root(np.array([[0.0, 0.0], [0.0, 1e6]]), np.full(num_frames, speed), fps)


#: The built-in curves' turn rate (rad/s): a 3 m circle at walking speed, inside the 90th percentile of the training
#: clips' turn rates both walking (0.49 rad/s) and running (0.43); ``experiments/locomotion/path_turn_rates.py``.
TURN_RATE_RAD_S = 0.4
#: The smallest default radius (m), the walking speed's.
MIN_RADIUS_M = 3.0


def turn_radius(speed: float) -> float:
    """The built-in curves' default radius (m) at ``speed`` (m/s): 3 m, or wider where that would turn faster than
    :data:`TURN_RATE_RAD_S` (6.5 m at the running speed 2.6 m/s)."""
    return max(MIN_RADIUS_M, float(speed) / TURN_RATE_RAD_S)


def _arc(radius: float, side: float, count: int) -> np.ndarray:
    """A full circle of ``count`` points from the origin, heading +Z, turning left (``side=1``: towards +X, the
    character's left with Y up) or right (``-1``)."""
    a = np.linspace(0, 2 * np.pi, count + 1)[:-1]
    return np.stack([side * radius * (1 - np.cos(a)), radius * np.sin(a)], axis=-1)


def circle(num_frames: int, fps: float, speed: float = 1.2, radius: float | None = None) -> np.ndarray:
    """A circle turning left from the origin (heading +Z, towards +X), of radius ``radius`` (default :func:`turn_radius`)."""
    radius = turn_radius(speed) if radius is None else radius
    return path_to_root(_arc(radius, 1.0, 720), np.full(num_frames, speed), fps, closed=True)


def figure_eight(num_frames: int, fps: float, speed: float = 1.2, radius: float | None = None) -> np.ndarray:
    """Two circles of ``radius`` (default :func:`turn_radius`) that touch at their crossing point: a left-hand
    loop and a right-hand one. It starts at the origin heading +Z on the far side of the left-hand loop, so half a
    loop turning left comes first, then the crossing and the whole right-hand loop (a path of a few seconds turns
    both ways, unlike the circle). The turn rate is the circle's; its sign flips at the crossing (the smoothing in
    :func:`make_path` spreads the flip over about half a second)."""
    radius = turn_radius(speed) if radius is None else radius
    pts = np.concatenate([_arc(radius, 1.0, 720), _arc(radius, -1.0, 720)])
    pts = np.roll(pts, -360, axis=0)  # start half-way round the left-hand loop, where it heads -Z ...
    pts = pts[0] - pts  # ... turned by 180 degrees about that point: the origin, heading +Z, still turning left
    return path_to_root(pts, np.full(num_frames, speed), fps, closed=True)


def stop_and_go(num_frames: int, fps: float, speed: float = 1.2, period_s: float = 6.0) -> np.ndarray:
    """Straight line; walk for half a period, stand for a quarter, with smooth ramps."""
    t = np.arange(num_frames) / fps
    phase = np.mod(t, period_s) / period_s
    profile = np.clip(np.minimum(phase, 0.75 - phase) * 8.0, 0.0, 1.0)  # ramp up, hold, ramp down, stand
    return path_to_root(np.array([[0.0, 0.0], [0.0, 1e6]]), speed * profile, fps)


def from_csv(path, num_frames: int, fps: float, speed: float = 1.2) -> np.ndarray:
    """Waypoints from a CSV file with columns ``x,z`` in metres (a header row is allowed)."""
    rows = []
    with open(path, newline="") as f:
        for line_no, row in enumerate(csv.reader(f), 1):
            if not row or row[0].strip().lower() in ("x", "#"):
                continue
            try:
                rows.append([float(row[0]), float(row[1])])
            except (ValueError, IndexError):
                raise ValueError(f"{path}:{line_no}: expected two numbers 'x,z' in metres, got {row}") from None
    return path_to_root(np.array(rows), np.full(num_frames, speed), fps)


def smooth_root(root: np.ndarray, fps: float, root_sigma_s: float = 0.2, heading_sigma_s: float = 0.2) -> np.ndarray:
    """``root (F, 3)`` with its ground track and its (unwrapped) heading smoothed, as in
    :func:`moglow_jax.data.features.root_trajectory`. The ends are extended by point reflection before smoothing,
    so a path keeps its start and end points and a straight stretch at constant speed stays exactly as it was."""
    root = np.asarray(root, float)
    pad = min(len(root) - 1, int(np.ceil(3 * max(root_sigma_s, heading_sigma_s) * fps)))
    if pad < 1:
        return root.copy()
    ext = reflect_ends(root, pad)
    out = ext.copy()
    out[:, :2] = gaussian_smooth(ext[:, :2], root_sigma_s * fps)
    out[:, 2] = gaussian_smooth(ext[:, 2], heading_sigma_s * fps)
    return out[pad : pad + len(root)]


BUILT_IN = {"straight": straight, "circle": circle, "figure-eight": figure_eight, "stop-and-go": stop_and_go}


def make_path(name: str, num_frames: int, fps: float, speed: float = 1.2, csv_file: str | None = None,
              root_sigma_s: float = 0.2, heading_sigma_s: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """``(root (F, 3), controls (F, 3))`` for a built-in path or a CSV of waypoints, smoothed (:func:`smooth_root`)."""
    if csv_file:
        root = from_csv(csv_file, num_frames, fps, speed)
    elif name in BUILT_IN:
        root = BUILT_IN[name](num_frames, fps, speed)
    else:
        raise ValueError(f"unknown path {name!r}; choose from {sorted(BUILT_IN)} or give a CSV of waypoints")
    root = smooth_root(root, fps, root_sigma_s, heading_sigma_s)
    return root, controls_from_root(root)
