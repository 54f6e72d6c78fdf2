"""Fetch the Bandai-Namco dataset 2 from its public GitHub source, verified and resumable.

Files land as ``<dest>/ds2/<name>.bvh.gz`` with ``<dest>/splits/{train,val,test}.txt``, the layout of
the shared copy. Every file's SHA-256 (of the original, uncompressed BVH) is checked against
``resources/bandai_ds2.json``; a mismatch is rejected and nothing is written for it. A rerun skips the
files already present and verified, so an interrupted download resumes where it stopped.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import sys
import time
import urllib.error
import urllib.request
from importlib import resources
from pathlib import Path

COMMIT = "74ead3ba1ae4696404e6086233779f60de8bf9ef"
BASE_URL = (
    "https://raw.githubusercontent.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset/"
    f"{COMMIT}/dataset/Bandai-Namco-Research-Motiondataset-2/data/"
)


class DownloadError(RuntimeError):
    pass


def catalogue() -> dict:
    return json.loads(resources.files("moglow_jax.data").joinpath("resources/bandai_ds2.json").read_text())


def _verified(path: Path, digest: str) -> bool:
    try:
        return hashlib.sha256(gzip.decompress(path.read_bytes())).hexdigest() == digest
    except (OSError, EOFError):
        return False


def download(dest, base_url: str = BASE_URL, names: list[str] | None = None, retries: int = 3, timeout: float = 60.0,
             log=print) -> dict:
    """Download (or resume) into ``dest``; returns counts ``{"fetched", "skipped", "rejected"}``.

    Raises :class:`DownloadError` listing the files that failed verification or could not be fetched
    (the verified ones stay, so a rerun continues).
    """
    cat = catalogue()
    dest = Path(dest)
    (dest / "ds2").mkdir(parents=True, exist_ok=True)
    (dest / "splits").mkdir(parents=True, exist_ok=True)
    names = list(cat["sha256"]) if names is None else names
    counts = {"fetched": 0, "skipped": 0, "rejected": 0}
    failures = []
    for i, name in enumerate(names):
        digest = cat["sha256"][name]
        target = dest / "ds2" / f"{name}.gz"
        if target.exists() and _verified(target, digest):
            counts["skipped"] += 1
            continue
        data = None
        for attempt in range(retries):
            try:
                with urllib.request.urlopen(base_url + name, timeout=timeout) as r:
                    data = r.read()
                break
            except (urllib.error.URLError, TimeoutError, ConnectionError) as e:
                if attempt == retries - 1:
                    failures.append(f"{name}: {e}")
                time.sleep(0.2 * (attempt + 1))
        if data is None:
            continue
        if hashlib.sha256(data).hexdigest() != digest:
            counts["rejected"] += 1
            failures.append(f"{name}: SHA-256 mismatch (corrupted or changed upstream); not saved")
            continue
        tmp = target.with_name(target.name + ".part")
        tmp.write_bytes(gzip.compress(data, mtime=0))
        tmp.replace(target)
        counts["fetched"] += 1
        if log and (i + 1) % 50 == 0:
            log(f"  {i + 1}/{len(names)} files")
    for split, members in cat["splits"].items():
        keep = [f"ds2/{n}.gz" for n in members if n in names]
        (dest / "splits" / f"{split}.txt").write_text("\n".join(keep) + "\n")
    (dest / "README.md").write_text(
        f"Bandai-Namco-Research-Motiondataset, dataset 2 ({cat['source']}).\nLicence: {cat['licence']}.\n"
        "Each .bvh.gz holds the original .bvh bytes (gzip -dc gives them back).\n"
    )
    if failures:
        raise DownloadError(f"{len(failures)} file(s) failed:\n  " + "\n  ".join(failures[:20]))
    return counts


if __name__ == "__main__":  # pragma: no cover
    print(download(sys.argv[1]))
