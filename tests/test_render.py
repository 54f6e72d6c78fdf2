"""Rendering: the GIF has the frames asked for and shows the figure moving."""

import numpy as np
from PIL import Image, ImageChops, ImageSequence

from moglow_jax.synthesis import render

PARENTS = [-1, 0, 1, 0, 3]  # hips, spine, head, leg, foot


def _figure(frames: int, swing: float) -> np.ndarray:
    """A stick figure walking along +Z whose leg swings by ``swing`` metres."""
    t = np.arange(frames) / 10.0
    base = np.array([[0, 1.0, 0], [0, 1.4, 0], [0, 1.7, 0], [0, 0.5, 0], [0, 0.05, 0]], float)
    world = np.repeat(base[None], frames, axis=0)
    world[:, :, 2] += 0.5 * t[:, None]  # walks forward
    world[:, 3:, 2] += swing * np.sin(2 * np.pi * t)[:, None]  # the leg swings
    return world


def _frames(path):
    with Image.open(path) as im:
        return [f.convert("L").copy() for f in ImageSequence.Iterator(im)]


def _mean_change(frames):
    return np.mean([np.asarray(ImageChops.difference(a, b), float).mean() for a, b in zip(frames, frames[1:])])


def test_gif_has_the_requested_frames_and_the_figure_moves(tmp_path):
    world = _figure(40, swing=0.4)
    files = render.render_animation(world, PARENTS, world[:, 0, ::2], tmp_path / "walk", fps=10, max_frames=12)
    gif = [f for f in files if f.suffix == ".gif"][0]
    moving = _frames(gif)
    assert len(moving) == 12
    # The same walk with the leg held still: only the title and the ground change between frames.
    still = _figure(40, swing=0.0)
    still[:] = still[:1]
    files = render.render_animation(still, PARENTS, still[:, 0, ::2], tmp_path / "still", fps=10, max_frames=12)
    frozen = _frames([f for f in files if f.suffix == ".gif"][0])
    assert len(frozen) == 12
    assert _mean_change(moving) > 3 * _mean_change(frozen)


def test_still_image_is_written(tmp_path):
    world = _figure(20, swing=0.3)
    out = render.render_still(world, PARENTS, world[:, 0, ::2], tmp_path / "still.png", count=4)
    with Image.open(out) as im:
        assert im.size[0] > 100 and len(set(np.asarray(im.convert("L")).ravel())) > 10  # not a blank image
