"""The locomotion dataset: splits, labels, cached featurisation, augmentation, normalisation (the training and
evaluation windows: :mod:`moglow_jax.data.sampler`).

Data location: the ``data_dir`` argument, else ``$MOGLOW_DATA``, else ``../shared/data/bandai-locomotion``
relative to the working directory. Cache: ``$MOGLOW_CACHE`` or ``~/.cache/moglow-jax``; one ``.npz`` per
(split, settings), keyed by the files' names, sizes and modification times, the settings and
:data:`FEATURE_VERSION`, written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .bvh import read_bvh
from .features import (
    CONTACT_JOINTS,
    DEFAULT_FEATURES,
    LEGACY_FEATURES,
    Features,
    FeatureSettings,
    Skeleton,
    bvh_features,
    mirror,
    time_reverse,
)

__all__ = ["FeatureSettings", "LEGACY_FEATURES"]  # re-exported: the settings are the dataset's as much as the featuriser's
FEATURE_VERSION = 3  # 3: root_ends="reflect" reflects about the end frames' trend
DEFAULT_DATA_DIR = Path("..") / "shared" / "data" / "bandai-locomotion"
NAME_PATTERN = re.compile(r"dataset-2_(?P<content>[a-z-]+)_(?P<style>[a-z]+)_(?P<take>\d+)\.bvh(\.gz)?$")
CONTENTS = ("run", "walk", "walk-turn-left", "walk-turn-right")
STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")


class DataNotFoundError(FileNotFoundError):
    pass


def resolve_data_dir(data_dir=None) -> Path:
    path = Path(data_dir or os.environ.get("MOGLOW_DATA") or DEFAULT_DATA_DIR)
    if not (path / "splits").is_dir():
        raise DataNotFoundError(
            f"motion data not found at {path.resolve()} (no splits/ folder). Get it with "
            f"`moglow-jax download --dest {path}` (fetches the Bandai-Namco dataset 2 from GitHub and verifies it), "
            f"or point --data / $MOGLOW_DATA at a copy laid out as ds2/*.bvh.gz with splits/*.txt."
        )
    return path


def split_files(data_dir, split: str) -> list[Path]:
    data_dir = resolve_data_dir(data_dir)
    listing = data_dir / "splits" / f"{split}.txt"
    if not listing.exists():
        raise DataNotFoundError(f"no split file {listing} (expected train, val or test)")
    rels = [l.strip() for l in listing.read_text().splitlines() if l.strip()]
    missing = [r for r in rels if not (data_dir / r).exists()]
    if missing:
        raise DataNotFoundError(f"{listing}: {len(missing)} listed files are missing under {data_dir}, e.g. {missing[0]}")
    return [data_dir / r for r in rels]


def labels(path) -> dict:
    """``content``, ``style`` and ``take`` from a file name ``dataset-2_<content>_<style>_<take>.bvh[.gz]``."""
    m = NAME_PATTERN.search(Path(path).name)
    if not m:
        raise ValueError(f"{path}: file name does not follow dataset-2_<content>_<style>_<take>.bvh")
    return {"content": m["content"], "style": m["style"], "take": int(m["take"])}


@dataclass
class Clip:
    name: str
    content: str
    style: str
    features: Features
    augmentation: str = "none"  # none, mirror, reverse, mirror+reverse


def _cache_dir() -> Path:
    return Path(os.environ.get("MOGLOW_CACHE", Path.home() / ".cache" / "moglow-jax"))


def _cache_key(files: list[Path], settings: FeatureSettings) -> str:
    """Featuriser version and settings, then each file's absolute path, size, nanosecond mtime and inode: two
    folders never share an entry, and an edited file misses the cache."""
    h = hashlib.sha256()
    h.update(json.dumps({"v": FEATURE_VERSION, "settings": asdict(settings)}, sort_keys=True).encode())
    for f in files:
        st = f.stat()
        h.update(f"{Path(f).resolve()}:{st.st_size}:{st.st_mtime_ns}:{st.st_ino}\n".encode())
    return h.hexdigest()[:24]


def clips_from_bvhs(items, settings: FeatureSettings, skeleton: Skeleton) -> list[Clip]:
    """Featurise already-read files ``[(path, BVH), ...]`` on a given skeleton (no cache)."""
    clips = []
    for path, bvh in items:
        try:
            lab = labels(path)
        except ValueError:
            lab = {"content": "unknown", "style": "unknown"}
        feats = bvh_features(bvh, settings, skeleton)
        clips.append(Clip(Path(path).name, lab["content"], lab["style"], feats))
    return clips


def load_clips(files: list[Path], settings: FeatureSettings = DEFAULT_FEATURES, cache: bool = True) -> list[Clip]:
    """Featurise BVH files (any folder), through the cache."""
    files = [Path(f) for f in files]
    cache_file = _cache_dir() / f"features-{_cache_key(files, settings)}.npz" if cache else None
    if cache_file is not None and cache_file.exists():
        try:
            return _read_cache(cache_file, files, settings)
        except Exception:  # a damaged cache is rebuilt, never trusted
            pass
    clips = []
    skeleton = None
    for f in files:
        bvh = read_bvh(f)
        skeleton = skeleton or Skeleton.from_bvh(bvh)
        try:
            lab = labels(f)
        except ValueError:
            lab = {"content": "unknown", "style": "unknown"}
        clips.append(Clip(f.name, lab["content"], lab["style"], bvh_features(bvh, settings, skeleton)))
    if cache_file is not None:
        _write_cache(cache_file, clips)
    return clips


def _write_cache(path: Path, clips: list[Clip]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lengths = np.array([c.features.num_frames for c in clips])
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
    np.savez(
        tmp,
        poses=np.concatenate([c.features.poses for c in clips]),
        root=np.concatenate([c.features.root for c in clips]),
        controls=np.concatenate([c.features.controls for c in clips]),
        lengths=lengths,
        names=np.array([c.name for c in clips]),
        content=np.array([c.content for c in clips]),
        style=np.array([c.style for c in clips]),
        joints=np.array(clips[0].features.skeleton.pose_joints),
        **({"contacts": np.concatenate([c.features.contacts for c in clips])} if clips[0].features.contacts is not None else {}),
    )
    tmp.replace(path)


def _read_cache(path: Path, files: list[Path], settings: FeatureSettings) -> list[Clip]:
    with np.load(path) as z:
        if list(z["names"]) != [f.name for f in files]:
            raise ValueError("stale cache")
        skeleton = Skeleton(tuple(str(j) for j in z["joints"]))
        bounds = np.concatenate([[0], np.cumsum(z["lengths"])])
        poses, root, controls = z["poses"], z["root"], z["controls"]
        contacts = z["contacts"] if settings.contacts else None
        return [
            Clip(str(n), str(c), str(s), Features(poses[a:b], root[a:b], controls[a:b], settings.fps, skeleton,
                                                  None if contacts is None else contacts[a:b]))
            for n, c, s, a, b in zip(z["names"], z["content"], z["style"], bounds[:-1], bounds[1:])
        ]


def spread(items: list, n: int) -> list:
    """``n`` items spread evenly over ``items`` (every ``len // n``-th, the first ``n`` of them); all for ``n`` = 0.

    A split's files are sorted by content and style, so a spread subset keeps clips of every (content, style)."""
    return list(items)[:: max(1, len(items) // n)][:n] if n else list(items)


def load_split(split: str, data_dir=None, settings: FeatureSettings = DEFAULT_FEATURES, cache: bool = True,
               max_clips: int = 0) -> list[Clip]:
    """The clips of a split; with ``max_clips``, a :func:`spread` subset (only those files are read)."""
    return load_clips(spread(split_files(data_dir, split), max_clips), settings, cache)


def augment(clips: list[Clip], mirrored: bool = True, reversed_: bool = True) -> list[Clip]:
    """Each clip, plus its mirror image and its time reversal (and both), as the paper's augmentation."""
    out = []
    for c in clips:
        variants = [("none", c.features)]
        if mirrored:
            variants.append(("mirror", mirror(c.features)))
        if reversed_:
            variants += [(f"{a}+reverse" if a != "none" else "reverse", time_reverse(f)) for a, f in list(variants)]
        out += [Clip(c.name, c.content, c.style, f, a) for a, f in variants]
    return out


#: Pose features that never vary (the hips' local x and z when the root is the unsmoothed projected hips) would give
#: the flow a singular density and an unbounded likelihood. They are normalised with this scale (metres)
#: and jittered with unit Gaussian noise in normalised units (1 mm) in training and evaluation windows.
CONSTANT_FEATURE_JITTER_M = 1e-3
#: The contacts are binary; a flow needs a density. They are dequantised with Gaussian noise of this standard
#: deviation (in label units) in training and evaluation windows, so each contact feature's density is a mixture
#: of two narrow Gaussians at 0 and 1: smooth, unlike uniform dequantisation's box densities, whose edges a flow
#: can only approximate. Samples are read back as in contact where the value exceeds 0.5 (:data:`CONTACT_LEVEL`).
CONTACT_DEQUANTISATION = 0.1
CONTACT_LEVEL = 0.5


@dataclass
class Normaliser:
    """Per-feature mean and standard deviation (poses: D values, controls: C values), saved with a model.

    ``constant``: pose features with no variance in the fitting data. With ``drop_constant`` False they stay in
    the model's input, normalised with :data:`CONSTANT_FEATURE_JITTER_M` and jittered; with it True the model
    sees only the varying features (:attr:`feature_dim` of them). Either way :meth:`unposes` puts the constants
    back at their value.
    """

    pose_mean: np.ndarray
    pose_std: np.ndarray
    control_mean: np.ndarray
    control_std: np.ndarray
    constant: np.ndarray = None
    drop_constant: bool = False
    num_contacts: int = 0  # the last ``num_contacts`` pose features are foot contacts (CONTACT_JOINTS)

    def __post_init__(self):
        if self.constant is None:
            self.constant = np.zeros(len(self.pose_mean), bool)
        self.constant = np.asarray(self.constant, bool)
        self.drop_constant = bool(self.drop_constant)
        self.num_contacts = int(self.num_contacts)

    @classmethod
    def fit(cls, clips: list[Clip], eps: float = 1e-4, drop_constant: bool = False, trim_ends: int = 0) -> Normaliser:
        """Fitted on every frame of ``clips``, or with ``trim_ends`` the frames more than that many from a clip's
        ends (clips too short for any are left out)."""
        parts = [(c, slice(trim_ends, c.features.num_frames - trim_ends)) for c in clips]
        parts = [(c, k) for c, k in parts if k.stop > k.start]
        if not parts:
            raise ValueError(f"Normaliser.fit: no clip is longer than {2 * trim_ends} frames (trim_ends={trim_ends})")
        poses = np.concatenate([c.features.pose_vectors()[k] for c, k in parts])
        controls = np.concatenate([c.features.controls[k] for c, k in parts])
        num_contacts = 0 if parts[0][0].features.contacts is None else len(CONTACT_JOINTS)
        # Contacts are scored dequantised: their spread includes the noise, so no contact feature is constant.
        std = np.sqrt(poses.var(0) + np.where(np.arange(poses.shape[1]) >= poses.shape[1] - num_contacts,
                                              CONTACT_DEQUANTISATION**2, 0.0))
        constant = std < 1e-9
        std = np.where(constant, CONSTANT_FEATURE_JITTER_M, np.maximum(std, eps))
        return cls(poses.mean(0), std, controls.mean(0), np.maximum(controls.std(0), eps), constant, drop_constant,
                   num_contacts)

    @property
    def contact(self) -> np.ndarray:
        """Boolean mask of the contact features among all pose features."""
        mask = np.zeros(len(self.pose_mean), bool)
        mask[len(mask) - self.num_contacts :] = True
        return mask

    @property
    def modelled(self) -> np.ndarray:
        """Boolean mask of the pose features the model sees."""
        return ~self.constant if self.drop_constant else np.ones(len(self.pose_mean), bool)

    def raw_nll(self, nll: float) -> float:
        """A mean NLL per modelled pose feature of the normalised features (nats per dimension) as the mean NLL of
        the raw features (metres; the contacts dequantised): plus the mean log standard deviation, the
        normalisation's log-Jacobian per dimension. Runs whose normalisers differ (other feature settings) compare
        by this, not by the normalised NLL."""
        return float(nll + np.log(self.pose_std[self.modelled]).mean())

    @property
    def feature_dim(self) -> int:
        """Pose features per frame the model sees (its ``pose_dim``)."""
        return int(self.modelled.sum())

    def jitter(self, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Normalised pose features ``(..., feature_dim)`` with noise where the data have none: unit noise on the
        constant features the model sees, and :data:`CONTACT_DEQUANTISATION` on the contacts; others untouched."""
        scale = np.zeros(len(self.pose_mean))
        if not self.drop_constant:
            scale[self.constant] = 1.0
        scale[self.contact] = CONTACT_DEQUANTISATION / self.pose_std[self.contact]
        scale = scale[self.modelled]
        if not scale.any():
            return poses
        noisy = scale > 0
        poses = poses.copy()
        poses[..., noisy] += (rng.standard_normal(poses[..., noisy].shape) * scale[noisy]).astype(poses.dtype)
        return poses

    def poses(self, x):
        """Raw pose vectors ``(..., D)`` to the model's normalised features ``(..., feature_dim)``."""
        z = (x - self.pose_mean) / self.pose_std
        return z[..., self.modelled] if self.drop_constant else z

    def unposes(self, x):
        """The model's features ``(..., feature_dim)`` to raw pose vectors ``(..., D)`` (float64), the constant
        features at their value (in the model's input they are jitter, or absent)."""
        x, varying = np.asarray(x), ~self.constant
        if not self.drop_constant:
            x = x[..., varying]
        full = np.broadcast_to(self.pose_mean, x.shape[:-1] + self.pose_mean.shape).astype(np.result_type(x, np.float64))
        full[..., varying] = x * self.pose_std[varying] + self.pose_mean[varying]
        return full

    def joints_and_contacts(self, x) -> tuple[np.ndarray, np.ndarray | None]:
        """The model's features ``(..., feature_dim)`` to local joints ``(..., J, 3)`` in metres and contacts
        ``(..., num_contacts)`` in {0, 1} (read at :data:`CONTACT_LEVEL`; ``None`` for a model without them)."""
        from .features import split_pose_vectors

        joints, contacts = split_pose_vectors(self.unposes(x), self.num_contacts)
        return joints, (None if contacts is None else (contacts > CONTACT_LEVEL).astype(np.float64))

    def controls(self, c):
        return (c - self.control_mean) / self.control_std

    def uncontrols(self, c):
        return c * self.control_std + self.control_mean

    def to_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> Normaliser:
        cast = {"drop_constant": bool, "num_contacts": int}
        return cls(**{k: cast[k](v) if k in cast else np.asarray(v, np.float64) for k, v in d.items()})
