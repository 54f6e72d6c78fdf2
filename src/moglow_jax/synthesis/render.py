"""Stick-figure rendering: an animation (GIF; MP4 when ffmpeg is present) and an overlaid still (PNG).

The camera follows the root, close enough that the figure fills about half of the frame's height; the ground
grid, the path (the next 3 s bold, the rest faint) and footprints where a foot was planted are drawn. Input:
world joint positions ``(F, J, 3)`` in metres, Y up, with the bones given as a parent index per joint. The GIF
is rendered at 10 frames per second with few colours, so that 15 s stay small.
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


def planted_feet(world: np.ndarray, joints, fps: float, contacts: np.ndarray | None = None) -> np.ndarray:
    """Footprints ``(N, 3)``: first frame, ground x and z of every run of toe contact (the sample's own contacts, or
    those found in the positions)."""
    from ..data.features import CONTACT_JOINTS, Skeleton, foot_contacts

    joints = list(joints)
    if not all(n in joints for n in CONTACT_JOINTS):
        return np.zeros((0, 3))
    if contacts is None:
        contacts = foot_contacts(world, Skeleton(tuple(joints)), fps)
    prints = []
    for k, name in enumerate(CONTACT_JOINTS):
        if not name.startswith("Toes"):
            continue
        c = np.asarray(contacts[:, k]) > 0.5
        starts = np.flatnonzero(c & ~np.concatenate([[False], c[:-1]]))
        p = world[:, joints.index(name)]
        prints += [(t, p[t, 0], p[t, 2]) for t in starts]
    return np.array(sorted(prints)).reshape(-1, 3)


def _ground(ax, centre, half, path, frame=None, fps=20.0, footprints=None, labels=True):
    g = np.arange(np.floor(centre[0] - half), np.ceil(centre[0] + half) + 1)
    h = np.arange(np.floor(centre[1] - half), np.ceil(centre[1] + half) + 1)
    for x in g:
        ax.plot([x, x], [h[0], h[-1]], [0, 0], color="0.85", lw=0.5)
    for z in h:
        ax.plot([g[0], g[-1]], [z, z], [0, 0], color="0.85", lw=0.5)
    inside = lambda p: (np.abs(p[:, 0] - centre[0]) < half) & (np.abs(p[:, 1] - centre[1]) < half)
    if frame is None:
        ax.plot(path[:, 0], path[:, 1], np.zeros(len(path)), color="C3", lw=1, alpha=0.6)
    else:  # the path ahead (3 s) bold, the rest faint
        ahead = path[frame : frame + int(3 * fps)]
        faint = path[inside(path)]
        ax.plot(faint[:, 0], faint[:, 1], np.zeros(len(faint)), color="C3", lw=0.6, alpha=0.3)
        ax.plot(ahead[:, 0], ahead[:, 1], np.zeros(len(ahead)), color="C3", lw=2.0)
    if footprints is not None and len(footprints):
        shown = footprints[footprints[:, 0] <= (len(path) if frame is None else frame)]
        shown = shown[inside(shown[:, 1:])]
        ax.scatter(shown[:, 1], shown[:, 2], np.zeros(len(shown)), color="k", s=12, marker="s", depthshade=False)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(0, 2 * half)
    if labels:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_zlabel("y (m)")
    else:
        ax.set_axis_off()


def render_animation(world: np.ndarray, parents, path_xz: np.ndarray, out_stem, fps: float, max_frames: int = 300,
                     stride: int | None = None, footprints: np.ndarray | None = None) -> list[Path]:
    """Writes ``<out_stem>.gif`` (and ``.mp4`` with ffmpeg, at the full frame rate) of the first ``max_frames``
    frames; the GIF shows every ``stride``-th frame (default: about 10 per second). Returns the written paths."""
    plt = _setup()
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    world = world[:max_frames]
    hips = world[:, 0]
    fig = plt.figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot(projection="3d")
    fig.subplots_adjust(0, 0, 1, 1)

    def update(i):
        ax.cla()
        _ground(ax, (hips[i, 0], hips[i, 2]), 1.0, path_xz, i, fps, footprints, labels=False)
        _draw(ax, world[i], parents)
        ax.set_zlim(0, 1.9)
        ax.set_box_aspect((1, 1, 0.95), zoom=1.45)
        ax.view_init(elev=12, azim=-60)
        ax.text2D(0.03, 0.95, f"{i / fps:5.1f} s", transform=ax.transAxes, fontsize=9)
        return []

    stride = stride or max(1, round(fps / 10))
    out, stem = [], Path(out_stem)
    gif = stem.with_suffix(".gif")
    FuncAnimation(fig, update, frames=range(0, len(world), stride), blit=False).save(
        gif, writer=PillowWriter(fps=fps / stride), savefig_kwargs={"facecolor": "white"})
    _quantise_gif(gif, colours=16)
    out.append(gif)
    if shutil.which("ffmpeg"):
        mp4 = stem.with_suffix(".mp4")
        FuncAnimation(fig, update, frames=len(world), blit=False).save(mp4, writer=FFMpegWriter(fps=fps))
        out.append(mp4)
    plt.close(fig)
    return out


def _quantise_gif(path: Path, colours: int) -> None:
    """Rewrite a GIF with one small shared palette (line drawings need few colours; the file shrinks several-fold)."""
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        duration = im.info.get("duration", 100)
        frames = [f.convert("RGB") for f in ImageSequence.Iterator(im)]
    palette = frames[0].quantize(colours)
    small = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    tmp = path.with_name(path.stem + ".tmp.gif")
    small[0].save(tmp, save_all=True, append_images=small[1:], duration=duration, loop=0, optimize=True)
    tmp.replace(path)


def render_still(world: np.ndarray, parents, path_xz: np.ndarray, out_png, count: int = 8,
                 footprints: np.ndarray | None = None) -> Path:
    """Several frames, evenly spaced, overlaid on one image with the whole path and the footprints."""
    plt = _setup()
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    xs, zs = world[:, 0, 0], world[:, 0, 2]
    centre = ((xs.min() + xs.max()) / 2, (zs.min() + zs.max()) / 2)
    half = max(xs.max() - xs.min(), zs.max() - zs.min(), 2.0) / 2 + 0.5
    _ground(ax, centre, half, path_xz, footprints=footprints)
    ax.set_zlim(0, 2 * half)
    idx = np.linspace(0, len(world) - 1, count).astype(int)
    for k, i in enumerate(idx):
        _draw(ax, world[i], parents, color=plt.cm.viridis(k / max(count - 1, 1)))
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return Path(out_png)
