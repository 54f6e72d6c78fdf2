"""Stick-figure rendering: an animation (GIF; MP4 when ffmpeg is present) and an overlaid still (PNG).

The camera follows the root; the ground grid and the path are drawn. Input: world joint positions
``(F, J, 3)`` in metres, Y up, with the bones given as a parent index per joint.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np


def _setup():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw(ax, pose, parents, color="C0", alpha=1.0):
    for j, p in enumerate(parents):
        if p >= 0:
            ax.plot([pose[j, 0], pose[p, 0]], [pose[j, 2], pose[p, 2]], [pose[j, 1], pose[p, 1]], color=color, alpha=alpha, lw=2)


def _ground(ax, centre, half, path):
    g = np.arange(np.floor(centre[0] - half), np.ceil(centre[0] + half) + 1)
    h = np.arange(np.floor(centre[1] - half), np.ceil(centre[1] + half) + 1)
    for x in g:
        ax.plot([x, x], [h[0], h[-1]], [0, 0], color="0.85", lw=0.5)
    for z in h:
        ax.plot([g[0], g[-1]], [z, z], [0, 0], color="0.85", lw=0.5)
    ax.plot(path[:, 0], path[:, 1], np.zeros(len(path)), color="C3", lw=1, alpha=0.6)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(0, 2 * half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_zlabel("y (m)")


def render_animation(world: np.ndarray, parents, path_xz: np.ndarray, out_stem, fps: float, max_frames: int = 300,
                     stride: int = 1) -> list[Path]:
    """Writes ``<out_stem>.gif`` (and ``.mp4`` with ffmpeg); returns the written paths."""
    plt = _setup()
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    frames = world[: max_frames * stride : stride]
    hips = frames[:, 0]
    fig = plt.figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot(projection="3d")

    def update(i):
        ax.cla()
        _ground(ax, (hips[i, 0], hips[i, 2]), 1.5, path_xz)
        _draw(ax, frames[i], parents)
        ax.set_title(f"frame {i * stride}")
        return []

    anim = FuncAnimation(fig, update, frames=len(frames), blit=False)
    out = []
    stem = Path(out_stem)
    gif = stem.with_suffix(".gif")
    anim.save(gif, writer=PillowWriter(fps=fps / stride))
    out.append(gif)
    if shutil.which("ffmpeg"):
        mp4 = stem.with_suffix(".mp4")
        anim.save(mp4, writer=FFMpegWriter(fps=fps / stride))
        out.append(mp4)
    plt.close(fig)
    return out


def render_still(world: np.ndarray, parents, path_xz: np.ndarray, out_png, count: int = 8) -> Path:
    """Several frames, evenly spaced, overlaid on one image with the whole path."""
    plt = _setup()
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    xs, zs = world[:, 0, 0], world[:, 0, 2]
    centre = ((xs.min() + xs.max()) / 2, (zs.min() + zs.max()) / 2)
    half = max(xs.max() - xs.min(), zs.max() - zs.min(), 2.0) / 2 + 0.5
    _ground(ax, centre, half, path_xz)
    ax.set_zlim(0, 2 * half)
    idx = np.linspace(0, len(world) - 1, count).astype(int)
    for k, i in enumerate(idx):
        _draw(ax, world[i], parents, color=plt.cm.viridis(k / max(count - 1, 1)))
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return Path(out_png)
