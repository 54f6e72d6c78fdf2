"""Motion out as BVH: inverse kinematics on the capture's rig, read back by our reader, by an independent one
(bvhio) and, where installed, by Blender's own importer."""

from __future__ import annotations

import json
import shutil
import subprocess

import bvhio
import numpy as np
import pytest

from moglow_jax.data import dataset as D
from moglow_jax.data.bvh import read_bvh
from moglow_jax.data.features import reconstruct, resample
from moglow_jax.data.rig import RigError, capture_rig, load_rig
from moglow_jax.synthesis import inverse_kinematics as ik
from moglow_jax.synthesis.bvh_export import export_samples


@pytest.fixture(scope="module")
def rig_and_clip(data_dir):
    files = D.split_files(data_dir, "test")[:2]
    clips = D.load_clips(files)
    return capture_rig(files[0]), clips


def test_rig_round_trips_through_json(rig_and_clip, tmp_path):
    rig, _ = rig_and_clip
    rig.save(tmp_path)
    assert load_rig(tmp_path) == rig
    assert len(rig.pose_joints) == 21 and rig.pose_joints[0] == "Hips"
    with pytest.raises(RigError, match="no rig saved"):
        load_rig(tmp_path / "elsewhere")
    (tmp_path / "rig.json").write_text("{not json")
    with pytest.raises(RigError, match="not a valid rig file"):
        load_rig(tmp_path)


def test_featurised_real_clips_export_exactly(rig_and_clip, tmp_path):
    """A real clip, featurised (20 fps) then exported at 20 fps: FK of the file reproduces the positions and
    the root trajectory; at the capture's 30 fps (positions interpolated, so bone lengths wobble) within 1 cm."""
    rig, clips = rig_and_clip
    worlds = [reconstruct(c.features) for c in clips]
    for world, fps, tol_mean, tol_max in ((worlds[0], 20.0, 1e-3, 1e-2), (worlds[1], 20.0, 1e-3, 1e-2)):
        out = export_samples(world[None], fps, rig, tmp_path, out_fps=fps)
        back = ik.pose_positions(rig, read_bvh(out["files"][0]))
        err = np.linalg.norm(back - world, axis=-1)
        assert err.mean() < tol_mean and err.max() < tol_max, (err.mean(), err.max())
        hips = rig.pose_joints.index("Hips")
        np.testing.assert_allclose(back[:, hips], world[:, hips], atol=1e-5)  # the trajectory exactly
        # Resampling 30 to 20 fps interpolates positions linearly, which shortens moving bones by millimetres.
        assert out["fits"][0]["bone_length_max_abs_diff_m"] < 1e-2
    out = export_samples(worlds[0][None], 20.0, rig, tmp_path / "30")
    assert out["fps"] == rig.fps == 30.0  # exactly equal by construction: the rig rounds its rate to 1/1000 fps
    bvh = read_bvh(out["files"][0])
    target = resample(worlds[0], 20.0, 30.0)
    assert bvh.num_frames == len(target) and abs(bvh.frame_time - 1 / 30) < 1e-9
    err = np.linalg.norm(ik.pose_positions(rig, bvh) - target, axis=-1)
    # Interpolated twice (30 to 20 to 30 fps), bones are up to about 1 cm short in fast frames: the fit stays
    # within that, and exact on average.
    assert err.mean() < 2e-3 and err.max() < 2e-2, (err.mean(), err.max())
    assert bvh.names == [j.name for j in rig.joints]  # the capture's hierarchy and channel order
    assert [j.channels for j in bvh.joints] == [j.channels for j in rig.joints]


def test_independent_reader_agrees(rig_and_clip, tmp_path):
    rig, clips = rig_and_clip
    world = reconstruct(clips[0].features)
    path = export_samples(world[None], 20.0, rig, tmp_path, out_fps=20.0)["files"][0]
    root = bvhio.readAsHierarchy(path)
    for frame in (0, len(world) // 2, len(world) - 1):
        root.loadPose(frame)
        theirs = {j.Name: np.array(j.PositionWorld) for j, _, _ in root.layout()}
        mine = np.stack([theirs[n] for n in rig.pose_joints]) / rig.units_per_metre
        assert np.linalg.norm(mine - world[frame], axis=-1).max() < 1e-2


def test_mismatched_bone_lengths_are_reported_and_fitted(rig_and_clip):
    """Bones 5% too long: the fit is within the mismatch and the report says how large it is."""
    rig, clips = rig_and_clip
    world = reconstruct(clips[0].features)[:60]
    hips = world[:, :1]
    stretched = hips + 1.05 * (world - hips)
    report = ik.bone_length_report(rig, stretched)
    assert 0.003 < np.mean([b["mean_abs_diff_m"] for b in report.values()]) < 0.03
    bvh = ik.fit(rig, stretched)
    err = np.linalg.norm(ik.pose_positions(rig, bvh) - stretched, axis=-1)
    closed = ik.fit(rig, stretched, ik.FitSettings(iterations=0))
    err0 = np.linalg.norm(ik.pose_positions(rig, closed) - stretched, axis=-1)
    assert err.mean() < err0.mean()  # the refinement spreads the mismatch along the chains


def test_bad_positions_get_clear_errors(rig_and_clip, tmp_path):
    rig, clips = rig_and_clip
    world = reconstruct(clips[0].features)[:10]
    with pytest.raises(ValueError, match=r"\(frames, 21, 3\)"):
        ik.fit(rig, world[:, :20])
    bad = world.copy()
    bad[4, 3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite.*frame 4"):
        export_samples(bad[None], 20.0, rig, tmp_path)
    assert not list(tmp_path.glob("*.bvh"))


def test_euler_channels_follow_the_rig_order(rig_and_clip, data_dir):
    """Rotation channels are decoded by the reader's own convention: refitting a capture's first frames
    reproduces its positions, whatever the (ZXY) channel order."""
    rig, _ = rig_and_clip
    from moglow_jax.data.features import Skeleton, world_positions

    bvh = read_bvh(D.split_files(data_dir, "test")[0])
    world = world_positions(bvh, Skeleton.from_bvh(bvh))[:30]  # the capture itself: its bones are the rig's
    assert max(b["max_abs_diff_m"] for b in ik.bone_length_report(rig, world).values()) < 1e-9
    refit = ik.fit(rig, world, fps=bvh.fps)
    np.testing.assert_allclose(ik.pose_positions(rig, refit), world, atol=2e-3)  # the smoothness term costs ~1 mm
    closed = ik.fit(rig, world, ik.FitSettings(iterations=0), fps=bvh.fps)
    np.testing.assert_allclose(ik.pose_positions(rig, closed), world, atol=1e-9)


BLENDER_SCRIPT = """
import builtins, bpy, json, sys
# Blender 3.4's importer opens files in mode 'rU', which Python 3.11 (Debian's Blender build) rejects.
_open = builtins.open
builtins.open = lambda f, mode='r', *a, **k: _open(f, mode.replace('U', ''), *a, **k)
path, out = sys.argv[sys.argv.index('--') + 1:]
bpy.ops.object.select_all(action='SELECT'); bpy.ops.object.delete()
bpy.ops.import_anim.bvh(filepath=path, global_scale=0.01, axis_forward='-Z', axis_up='Y', update_scene_fps=True,
                        update_scene_duration=True, rotate_mode='NATIVE')
arm = bpy.context.selected_objects[0]
scene = bpy.context.scene
start, end = arm.animation_data.action.frame_range
res = {'frames': int(round(end - start)) + 1, 'fps': scene.render.fps / scene.render.fps_base, 'pos': {}}
scene.frame_start = int(start)
for f in (scene.frame_start, scene.frame_start + 10, scene.frame_start + int(end - start) // 2):
    scene.frame_set(f)
    res['pos'][str(f - scene.frame_start)] = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
json.dump(res, open(out, 'w'))
"""


@pytest.mark.blender
def test_blender_imports_the_exported_file(rig_and_clip, tmp_path):
    """Blender's own BVH importer (headless): frame count, frame rate and joint world positions match ours.
    Skipped only where Blender is not installed (`apt-get install blender`)."""
    blender = shutil.which("blender")
    if blender is None:
        pytest.skip("Blender is not installed (apt-get install blender)")
    rig, clips = rig_and_clip
    world = reconstruct(clips[0].features)[:40]
    path = export_samples(world[None], 20.0, rig, tmp_path)["files"][0]
    script = tmp_path / "import.py"
    script.write_text(BLENDER_SCRIPT)
    out = tmp_path / "blender.json"
    subprocess.run([blender, "-b", "--factory-startup", "--python", str(script), "--", path, str(out)], check=True,
                   capture_output=True, timeout=300)
    res = json.loads(out.read_text())
    bvh = read_bvh(path)
    assert res["frames"] == bvh.num_frames and abs(res["fps"] - 30.0) < 1e-6
    ours = ik.pose_positions(rig, bvh)
    for frame, positions in res["pos"].items():
        for k, name in enumerate(rig.pose_joints):
            # Blender is Z up: (x, y, z)_ours = (x, z, -y)_blender with axis_forward -Z, axis_up Y.
            x, y, z = positions[name]
            np.testing.assert_allclose([x, z, -y], ours[int(frame), k], atol=1e-3, err_msg=f"{name} frame {frame}")
