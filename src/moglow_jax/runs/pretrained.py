"""Pretrained models shipped with the package: ``pretrained:NAME`` wherever a run directory is read.

A pretrained model is a run directory without checkpoints: the run's ``config.json``, ``normaliser.json``,
``skeleton.json``, ``rig.json`` and ``start.json``, its parameters in ``params.npz`` (float16 by default, read back as
float32; the pytree's layout in ``params.json``), and ``manifest.json``: the commit and command that made it, its
test-split table, and the SHA-256 of every file, checked when it is loaded (a damaged file is named). The weights are
derived from the Bandai-Namco capture and carry its licence (CC BY-NC 4.0: each folder's ``LICENSE.txt`` and
``README.md``), apart from the code's MIT licence.

:func:`export` writes such a folder from a trained run's parameters and files; ``Run("pretrained:cpu")`` reads the
shipped one.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np

PREFIX = "pretrained:"
HERE = Path(__file__).resolve().parents[1] / "pretrained"
MANIFEST = "manifest.json"
PARAMS, LAYOUT = "params.npz", "params.json"
RUN_FILES = ("config.json", "normaliser.json", "skeleton.json", "rig.json", "start.json")


class PretrainedError(ValueError):
    """A pretrained model that is not shipped, or whose files do not match their recorded hashes."""


def available() -> list[str]:
    return sorted(p.name for p in HERE.iterdir() if (p / MANIFEST).exists())


def resolve(text: str) -> Path:
    """The folder of ``pretrained:NAME``."""
    name = text[len(PREFIX):]
    folder = HERE / name
    if not name or not (folder / MANIFEST).exists():
        raise PretrainedError(f"{text}: no such pretrained model; shipped: {', '.join(available()) or 'none'}")
    return folder


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def verify(folder: Path) -> dict:
    """The manifest, after checking every file it lists against its SHA-256."""
    manifest = json.loads((folder / MANIFEST).read_text())
    for name, digest in manifest["files"].items():
        path = folder / name
        if not path.exists():
            raise PretrainedError(f"{path}: missing from the pretrained model (reinstall moglow-jax)")
        if _sha256(path) != digest:
            raise PretrainedError(f"{path}: damaged (its SHA-256 does not match {MANIFEST}); reinstall moglow-jax")
    return manifest


def _encode(tree, leaves: list):
    if isinstance(tree, dict):
        return {"dict": {k: _encode(v, leaves) for k, v in tree.items()}}
    if isinstance(tree, list | tuple):
        return {"list" if isinstance(tree, list) else "tuple": [_encode(v, leaves) for v in tree]}
    leaves.append(np.asarray(tree))
    return {"leaf": len(leaves) - 1}


def _decode(layout, arrays):
    if "dict" in layout:
        return {k: _decode(v, arrays) for k, v in layout["dict"].items()}
    if "list" in layout:
        return [_decode(v, arrays) for v in layout["list"]]
    if "tuple" in layout:
        return tuple(_decode(v, arrays) for v in layout["tuple"])
    return arrays[f"leaf_{layout['leaf']}"]


def load_params(folder: Path):
    """The parameters of a pretrained folder (float32); call :func:`verify` first (``Run.load`` does)."""
    with np.load(folder / PARAMS) as z:
        arrays = {k: z[k].astype(np.float32) for k in z.files}
    return _decode(json.loads((folder / LAYOUT).read_text()), arrays)


def export(params, run_dir, out_dir, dtype: str = "float16", command: str = "", commit: str = "",
           table: dict | None = None, licence_dir=None) -> dict:
    """Write ``params`` (a run's, :meth:`moglow_jax.runs.Run.load`) and ``run_dir``'s files as a pretrained folder
    ``out_dir``; ``table``: its measured metrics; ``licence_dir``: the data's folder (its ``LICENSE.txt`` is copied).
    Returns the manifest."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        shutil.copyfile(Path(run_dir) / name, out / name)
    leaves: list = []
    layout = _encode(params, leaves)
    np.savez_compressed(out / PARAMS, **{f"leaf_{i}": a.astype(dtype) for i, a in enumerate(leaves)})
    (out / LAYOUT).write_text(json.dumps(layout))
    if licence_dir is not None:
        shutil.copyfile(Path(licence_dir) / "LICENSE.txt", out / "LICENSE.txt")
    files = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
    manifest = {"run": str(run_dir), "dtype": dtype, "commit": commit, "command": command, "table": table or {},
                "files": {name: _sha256(out / name) for name in files}}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return manifest
