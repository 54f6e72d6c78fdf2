"""The real dataset: every clip loads and agrees with the manifest; cache, normaliser, windows."""

from __future__ import annotations

import csv
import tracemalloc

import numpy as np
import pytest

from moglow_jax.data import dataset as D
from moglow_jax.data import features as F
from moglow_jax.data import sampler as S
from moglow_jax.data.bvh import forward_kinematics, read_bvh


@pytest.fixture(scope="module")
def manifest(data_dir):
    with open(data_dir / "manifest.csv") as f:
        return {row["file_gz"]: row for row in csv.DictReader(f)}


def test_every_clip_of_every_split_matches_the_manifest(data_dir, manifest):
    seen = 0
    for split in ("train", "val", "test"):
        for path in D.split_files(data_dir, split):
            rel = f"ds2/{path.name}"
            row = manifest[rel]
            assert row["split"] == split
            bvh = read_bvh(path)
            assert bvh.num_frames == int(row["frames"]), rel
            assert abs(bvh.fps - float(row["fps"])) < 1e-3, rel
            pos = forward_kinematics(bvh) * F.CM_TO_M
            # Bone lengths stay constant within the clip.
            for j, joint in enumerate(bvh.joints):
                if joint.parent > 0:
                    length = np.linalg.norm(pos[:, j] - pos[:, joint.parent], axis=-1)
                    assert np.ptp(length) < 1e-6 + 1e-6 * length.mean(), (rel, joint.name)
            # Ground path length of the hips at 30 fps matches the manifest to 1%.
            hips = pos[:, bvh.names.index("Hips")][:, [0, 2]]
            path_len = np.sum(np.linalg.norm(np.diff(hips, axis=0), axis=-1))
            assert abs(path_len - float(row["path_len_m"])) <= 0.01 * float(row["path_len_m"]) + 1e-3, rel
            lab = D.labels(path)
            assert (lab["content"], lab["style"]) == (row["content"], row["style"])
            seen += 1
    assert seen == len(manifest) == 962


def test_featurised_splits_cache_and_windows_in_the_legacy_features(data_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("MOGLOW_CACHE", str(tmp_path))
    clips = D.load_split("val", data_dir, D.LEGACY_FEATURES)
    assert len(list(tmp_path.glob("features-*.npz"))) == 1
    again = D.load_split("val", data_dir, D.LEGACY_FEATURES)
    for a, b in zip(clips, again):
        np.testing.assert_array_equal(a.features.poses, b.features.poses)
        np.testing.assert_array_equal(a.features.controls, b.features.controls)
        assert a.features.contacts is None and b.features.contacts is None
        assert (a.name, a.content, a.style) == (b.name, b.content, b.style)
    # Other settings, other cache entry.
    D.load_split("val", data_dir, D.FeatureSettings(fps=15.0, root_sigma_s=0.0, contacts=False))
    assert len(list(tmp_path.glob("features-*.npz"))) == 2

    aug = D.augment(clips)
    assert len(aug) == 4 * len(clips)
    norm = D.Normaliser.fit(aug)
    back = D.Normaliser.from_dict(norm.to_dict())
    np.testing.assert_allclose(back.pose_std, norm.pose_std)
    x = np.concatenate([c.features.pose_vectors() for c in aug])
    np.testing.assert_allclose(norm.poses(x).mean(0), 0, atol=1e-8)
    # Mirroring makes lateral motion and turning zero-mean over the augmented set.
    assert abs(norm.control_mean[0]) < 1e-9 and abs(norm.control_mean[2]) < 1e-9

    sampler = S.WindowSampler.from_clips(aug, norm, window=40, batch_size=8, seed=3)
    b1, b2 = sampler.batch(5), sampler.batch(5)
    np.testing.assert_array_equal(b1["poses"], b2["poses"])
    assert b1["poses"].shape == (8, 40, 63) and b1["controls"].shape == (8, 40, 3)
    assert not np.array_equal(sampler.batch(6)["poses"], b1["poses"])
    # A window is a contiguous run of one clip's normalised frames.
    start = np.random.default_rng([3, 5]).integers(0, sampler.num_windows, 8)[0]
    real = sampler.poses[sampler.starts[start] : sampler.starts[start] + 40]
    varying = ~norm.constant
    np.testing.assert_array_equal(b1["poses"][0][:, varying], real[:, varying])
    # The constant features (the hips' local x and z) carry unit jitter in normalised units, nothing else.
    assert norm.constant.sum() == 2 and np.all(real[:, norm.constant] == 0)
    assert 0.5 < np.std(b1["poses"][..., norm.constant]) < 1.5
    # Shards of a batch partition it.
    halves = [S.WindowSampler.from_clips(aug, norm, 40, 8, 3, shard=(i, 2)).batch(5)["poses"] for i in range(2)]
    np.testing.assert_array_equal(np.concatenate(halves), b1["poses"])

    # Dropping the constants: the model sees the 61 varying features, unposes restores the constants exactly.
    drop = D.Normaliser.from_dict(D.Normaliser.fit(aug, drop_constant=True).to_dict())
    assert drop.drop_constant and drop.feature_dim == 61
    y = drop.poses(x[:50])
    np.testing.assert_array_equal(y, norm.poses(x[:50])[:, varying])
    np.testing.assert_allclose(drop.unposes(y), x[:50], atol=1e-12)
    # Jittered in, constants out: unposes puts them back at their value in both modes.
    jittered = norm.jitter(norm.poses(x[:50]), np.random.default_rng(0))
    assert np.abs(jittered[:, norm.constant]).min() > 0
    np.testing.assert_allclose(norm.unposes(jittered), x[:50], atol=1e-12)
    windows = S.WindowSampler.from_clips(aug, drop, window=40, batch_size=8, seed=3).batch(5)["poses"]
    np.testing.assert_array_equal(windows, b1["poses"][..., varying])  # and no jitter anywhere


def test_contacts_are_cached_dequantised_in_windows_and_read_back(data_dir, tmp_path, monkeypatch):
    """MoGlow's features: no constant feature (the hips sway around the smoothed root), four contact features that
    survive the cache, carry Gaussian dequantisation noise of 0.1 (label units) in windows, and read back as the
    labels at the 0.5 level."""
    monkeypatch.setenv("MOGLOW_CACHE", str(tmp_path))
    clips = D.load_split("val", data_dir)
    cached = D.load_split("val", data_dir)
    for a, b in zip(clips, cached):
        np.testing.assert_array_equal(a.features.contacts, b.features.contacts)
    aug = D.augment(clips)
    norm = D.Normaliser.from_dict(D.Normaliser.fit(aug).to_dict())
    assert norm.num_contacts == 4 and not norm.constant.any() and norm.feature_dim == 67
    sampler = S.WindowSampler.from_clips(aug, norm, window=40, batch_size=64, seed=3)
    batch = sampler.batch(5)["poses"]
    assert batch.shape == (64, 40, 67)
    raw = norm.unposes(batch)
    labels = np.round(raw[..., 63:])
    assert set(np.unique(labels)) == {0.0, 1.0}
    np.testing.assert_allclose(np.std(raw[..., 63:] - labels), D.CONTACT_DEQUANTISATION, rtol=0.05)
    # The joints carry no noise: the window equals the stored frames there.
    start = np.random.default_rng([3, 5]).integers(0, sampler.num_windows, 64)[0]
    np.testing.assert_array_equal(batch[0, :, :63], sampler.poses[sampler.starts[start] : sampler.starts[start] + 40, :63])
    joints, contacts = norm.joints_and_contacts(batch)
    assert joints.shape == (64, 40, 21, 3)
    np.testing.assert_array_equal(contacts, labels)


def test_sampler_memory_grows_with_frames_not_windows(data_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("MOGLOW_CACHE", str(tmp_path))
    clips = D.load_split("val", data_dir)
    norm = D.Normaliser.fit(clips)
    frames = sum(c.features.num_frames for c in clips)
    tracemalloc.start()
    sampler = S.WindowSampler.from_clips(clips, norm, window=80, batch_size=4)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    materialised = sampler.num_windows * 80 * 66 * 4
    assert peak < 0.25 * materialised, (peak, materialised)
    assert peak < 200 * frames * 8


def test_windows_past_a_clips_end_are_padded_and_masked(data_dir, tmp_path, monkeypatch):
    """With ``min_real_frames`` the clips shorter than a window are trained on: every window holds at least that
    many of one clip's frames first (mask 1), then copies of the clip's last frame (mask 0); at
    ``min_real_frames = window`` the windows are exactly the whole-window sampler's."""
    monkeypatch.setenv("MOGLOW_CACHE", str(tmp_path))
    runs = [c for c in D.load_split("val", data_dir) if c.content == "run"]
    clips = [c for c in runs if c.features.num_frames < 80][:4] + [c for c in runs if c.features.num_frames >= 80][:2]
    norm = D.Normaliser.fit(clips)
    lengths = np.array([c.features.num_frames for c in clips])
    window, need = 80, 30
    assert lengths.min() >= need and (lengths < window).sum() == 4  # most runs are shorter than a window
    whole = S.WindowSampler.from_clips(clips, norm, window, batch_size=8, seed=3)
    assert whole.num_windows == np.maximum(lengths - window + 1, 0).sum() and "frame_mask" not in whole.batch(0)
    padded = S.WindowSampler.from_clips(clips, norm, window, batch_size=64, seed=3, min_real_frames=need)
    assert padded.num_windows == (lengths - need + 1).sum()
    batch = padded.batch(2)
    mask = batch["frame_mask"]
    assert mask.shape == (64, window) and np.all(mask[:, :need] == 1) and (mask == 0).any()
    assert np.all(np.diff(mask, axis=1) <= 0)  # real frames, then padding
    chosen = padded.starts[np.random.default_rng([3, 2]).integers(0, padded.num_windows, 64)]
    offsets = np.concatenate([[0], np.cumsum(lengths + window - need)[:-1]])
    for row, start in enumerate(chosen):
        k = np.searchsorted(offsets, start, side="right") - 1
        first = start - offsets[k]
        n = int(mask[row].sum())
        assert n == min(window, lengths[k] - first)
        frames = norm.poses(clips[k].features.pose_vectors())
        joints = ~norm.constant & ~norm.contact  # the batch jitters the constants and dequantises the contacts
        np.testing.assert_array_equal(batch["poses"][row, :n][:, joints], frames[first : first + n][:, joints].astype(np.float32))
        np.testing.assert_array_equal(batch["poses"][row, n:][:, joints],
                                      np.repeat(batch["poses"][row, n - 1 : n][:, joints], window - n, 0))
        np.testing.assert_array_equal(batch["controls"][row, n:], np.repeat(batch["controls"][row, n - 1 : n], window - n, 0))
    same = S.WindowSampler.from_clips(clips, norm, window, batch_size=8, seed=3, min_real_frames=window)
    np.testing.assert_array_equal(same.starts, whole.starts)
    np.testing.assert_array_equal(same.batch(4)["poses"], whole.batch(4)["poses"])
    assert np.all(same.batch(4)["frame_mask"] == 1)
    with pytest.raises(ValueError, match="min_real_frames must be between 1 and the window's 80 frames"):
        S.WindowSampler.from_clips(clips, norm, window, 8, min_real_frames=0)
    # The ends of every clip masked as well: the same windows, 0 on the first and last 12 frames of each clip.
    ends = S.WindowSampler.from_clips(clips, norm, window, batch_size=64, seed=3, min_real_frames=need, end_frames=12)
    np.testing.assert_array_equal(ends.batch(2)["poses"], batch["poses"])
    for k, n in enumerate(lengths):
        m = ends.frame_mask[offsets[k] : offsets[k] + n + window - need]
        np.testing.assert_array_equal(m, np.r_[np.zeros(12), np.ones(n - 24), np.zeros(12 + window - need)])


def test_missing_data_says_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.delenv("MOGLOW_DATA", raising=False)
    with pytest.raises(D.DataNotFoundError, match="moglow-jax download"):
        D.split_files(tmp_path / "nowhere", "train")


def test_data_dir_from_environment(data_dir, monkeypatch):
    monkeypatch.setenv("MOGLOW_DATA", str(data_dir))
    assert D.resolve_data_dir() == data_dir


def test_two_folders_with_the_same_names_and_stats_never_share_features(data_dir, tmp_path, monkeypatch):
    """A second folder whose files have the same names, sizes and modification times but other content gets its
    own features, not the first folder's from the cache."""
    import gzip
    import os
    import re

    monkeypatch.setenv("MOGLOW_CACHE", str(tmp_path / "cache"))
    src = D.split_files(data_dir, "val")[0]
    text = gzip.decompress(src.read_bytes()).decode() if src.suffix == ".gz" else src.read_text()
    name = src.name.removesuffix(".gz")
    header, motion = text.split("MOTION", 1)
    # Same length: every digit 1 of the motion section becomes a 2 (positions and angles change).
    other = header + "MOTION" + re.sub(r"(?<=\d)1", "2", motion)
    assert len(other) == len(text) and other != text
    folders = [tmp_path / "a", tmp_path / "b"]
    for folder, content in zip(folders, (text, other)):
        folder.mkdir()
        (folder / name).write_text(content)
        os.utime(folder / name, ns=(1_700_000_000_000_000_000, 1_700_000_000_000_000_000))
    first = D.load_clips([folders[0] / name])
    second = D.load_clips([folders[1] / name])
    assert not np.allclose(first[0].features.poses, second[0].features.poses)
    fresh = D.load_clips([folders[1] / name], cache=False)
    np.testing.assert_array_equal(second[0].features.poses, fresh[0].features.poses)


@pytest.mark.parametrize("drop_constant", [False, True])
def test_raw_nll_is_the_nll_of_the_unnormalised_features(drop_constant):
    """A density that is standard normal on the normalised features is, on the raw ones, the Gaussian of the
    normaliser's mean and standard deviation: its raw NLL per dimension, computed directly, is what
    ``raw_nll`` makes of the normalised NLL (over the modelled features only)."""
    rng = np.random.default_rng(0)
    std = rng.uniform(0.01, 2.0, 6)
    constant = np.array([False, False, True, False, False, False])
    norm = D.Normaliser(rng.normal(size=6), std, np.zeros(3), np.ones(3), constant, drop_constant)
    x = norm.pose_mean + rng.normal(size=(50, 6)) * std
    z = norm.poses(x)
    normalised = float(np.mean(0.5 * z**2 + 0.5 * np.log(2 * np.pi)))
    m = norm.modelled
    raw = float(np.mean(0.5 * ((x[:, m] - norm.pose_mean[m]) / std[m]) ** 2 + np.log(std[m]) + 0.5 * np.log(2 * np.pi)))
    np.testing.assert_allclose(norm.raw_nll(normalised), raw, rtol=1e-12)  # kept, a constant feature counts in both


def test_a_normaliser_fitted_without_the_clips_ends_is_the_one_fitted_on_the_trimmed_clips():
    rng = np.random.default_rng(1)
    skeleton = F.Skeleton(tuple(f"J{i}" for i in range(2)))

    def clip(frames):
        feats = F.Features(rng.normal(size=(frames, 2, 3)), np.zeros((frames, 3)), rng.normal(size=(frames, 3)), 20.0,
                           skeleton, None)
        return D.Clip(f"c{frames}", "walk", "normal", feats)

    clips = [clip(30), clip(9), clip(45)]
    trimmed = D.Normaliser.fit(clips, trim_ends=5)
    # The 9-frame clip has no frame 5 or more from both ends; the others are cut by 5 at each end.
    cut = [D.Clip(c.name, c.content, c.style, F.Features(c.features.poses[5:-5], c.features.root[5:-5],
                                                         c.features.controls[5:-5], 20.0, skeleton, None))
           for c in (clips[0], clips[2])]
    plain = D.Normaliser.fit(cut)
    np.testing.assert_allclose(trimmed.pose_std, plain.pose_std, rtol=1e-12)
    np.testing.assert_allclose(trimmed.control_mean, plain.control_mean, rtol=1e-12, atol=1e-15)
    assert not np.allclose(D.Normaliser.fit(clips).pose_std, plain.pose_std, rtol=1e-6)
    with pytest.raises(ValueError, match="no clip is longer than 100 frames"):
        D.Normaliser.fit(clips, trim_ends=50)
