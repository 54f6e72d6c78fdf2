"""Folders a user brings: files chosen by name, skeletons, units and axes checked by content, clear reports."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from moglow_jax.data import dataset as D
from moglow_jax.data import folders
from moglow_jax.data.bvh import BVH, read_bvh, write_bvh
from moglow_jax.data.features import Skeleton
from moglow_jax.data.rig import capture_rig


@pytest.fixture(scope="module")
def capture(data_dir):
    path = D.split_files(data_dir, "val")[0]
    bvh = read_bvh(path)
    bvh = BVH(bvh.joints, bvh.frame_time, bvh.motion[:60], bvh.source)  # 2 s is enough
    rig = capture_rig(path)
    return bvh, folders.ExpectedSkeleton(rig.pose_joints, tuple(rig.pose_parents()))


def _features(bvh, expected):
    return D.clips_from_bvhs([("x.bvh", bvh)], D.FeatureSettings(), Skeleton(expected.joints))[0].features


def test_only_bvh_files_each_clip_once(tmp_path, capture):
    bvh, _ = capture
    for name in ("walk.bvh", "walk.bvh.gz", "RUN.BVH", "turn.bvh.gz"):
        write_bvh(bvh, tmp_path / name)
    for name in ("walk.bvh.json", "run.bvh.tmp", ".hidden.bvh", "notes.txt"):
        (tmp_path / name).write_text("not motion")
    names = [p.name for p in folders.bvh_files(tmp_path)]
    assert names == ["RUN.BVH", "turn.bvh.gz", "walk.bvh"]
    with pytest.raises(FileNotFoundError, match="no .bvh or .bvh.gz files"):
        folders.bvh_files(tmp_path / "nothing-here" if (tmp_path / "nothing-here").mkdir() is None else None)


def test_missing_or_renamed_joints_are_reported_by_file(tmp_path, capture):
    bvh, expected = capture
    renamed = BVH([replace(j, name="Toe_L") if j.name == "Toes_L" else j for j in bvh.joints], bvh.frame_time,
                  bvh.motion)
    write_bvh(bvh, tmp_path / "a_good.bvh")
    write_bvh(renamed, tmp_path / "b_renamed.bvh")
    with pytest.raises(folders.FolderError, match=r"b_renamed.bvh: does not fit .*missing joints \['Toes_L'\].*"
                                                  r"extra joints \['Toe_L'\]"):
        folders.read_folder(tmp_path, expected)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kept = folders.read_folder(tmp_path, expected, on_mismatch="skip")
    assert [p.name for p, _ in kept] == ["a_good.bvh"]
    assert any("b_renamed.bvh" in str(w.message) for w in caught)


def _scaled(bvh, factor):
    """Every length (offsets and position channels) times ``factor``."""
    scale = np.ones(bvh.motion.shape[1])
    for j, col in zip(bvh.joints, bvh.channel_offsets()):
        for k, ch in enumerate(j.channels):
            if ch.endswith("position"):
                scale[col + k] = factor
    return BVH([replace(j, offset=tuple(factor * v for v in j.offset)) for j in bvh.joints], bvh.frame_time,
               bvh.motion * scale)


def test_metres_are_converted_and_give_the_same_features(tmp_path, capture):
    bvh, expected = capture
    metres = _scaled(bvh, 0.01)
    write_bvh(metres, tmp_path / "metres.bvh")
    (path, converted), = folders.read_folder(tmp_path, expected)
    # Exactly equal by construction: the function returns one of two constants.
    assert (folders.units_per_metre(metres, expected), folders.units_per_metre(bvh, expected)) == (1.0, 100.0)
    np.testing.assert_allclose(_features(converted, expected).poses, _features(bvh, expected).poses, atol=1e-9)


def test_z_up_and_absurd_units_are_refused(tmp_path, capture):
    bvh, expected = capture
    # The whole figure turned so that +Y becomes +Z: the top root gets an extra 90-degree X rotation.
    assert bvh.joints[0].channels[4] == "Xrotation"
    motion = bvh.motion.copy()
    motion[:, 4] += 90.0
    z_up = BVH(bvh.joints, bvh.frame_time, motion)
    write_bvh(z_up, tmp_path / "z_up.bvh")
    with pytest.raises(folders.FolderError, match=r"z_up.bvh: the head is along \+Z from the toes; the model needs Y-up"):
        folders.read_folder(tmp_path, expected)
    tiny = _scaled(bvh, 1e-4)
    with pytest.raises(folders.FolderError, match="neither metres .* nor centimetres"):
        folders.units_per_metre(tiny, expected)


def test_a_moving_top_root_is_left_out_by_name(tmp_path, capture):
    bvh, expected = capture
    assert bvh.joints[0].name != "Hips" and bvh.joints[0].channels
    moving = bvh.motion.copy()
    moving[:, 0] += np.linspace(0, 5, len(moving))  # the top root now moves
    moved = BVH(bvh.joints, bvh.frame_time, moving)
    assert Skeleton.from_bvh(moved).pose_joints == expected.joints
    write_bvh(moved, tmp_path / "moving_root.bvh")
    (_, back), = folders.read_folder(tmp_path, expected)
    assert _features(back, expected).poses.shape[1] == len(expected.joints)


def test_a_corrupt_gzip_is_named(tmp_path, capture):
    bvh, expected = capture
    write_bvh(bvh, tmp_path / "good.bvh")
    (tmp_path / "broken.bvh.gz").write_bytes(b"\x1f\x8b\x08\x00garbage")
    with pytest.raises(folders.FolderError, match=r"broken.bvh.gz:1: corrupt gzip data"):
        folders.read_folder(tmp_path, expected)
    assert len(folders.read_folder(tmp_path, expected, on_mismatch="skip")) == 1
