"""The download command, offline, against a local HTTP server that serves one corrupted file."""

from __future__ import annotations

import functools
import gzip
import http.server
import threading

import pytest

from moglow_jax.data import download as dl

NAMES = ["dataset-2_run_active_001.bvh", "dataset-2_walk_normal_001.bvh", "dataset-2_run_active_002.bvh"]


@pytest.fixture
def server(data_dir, tmp_path):
    root = tmp_path / "upstream"
    root.mkdir()
    for n in NAMES:
        (root / n).write_bytes(gzip.decompress((data_dir / "ds2" / f"{n}.gz").read_bytes()))
    bad = root / NAMES[2]
    bad.write_bytes(bad.read_bytes().replace(b"0.000000", b"0.000001", 1))  # one changed digit
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    handler.log_message = lambda *a, **k: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/", root
    httpd.shutdown()


def test_download_verifies_rejects_and_resumes(server, data_dir, tmp_path):
    url, root = server
    dest = tmp_path / "data"
    with pytest.raises(dl.DownloadError, match="SHA-256 mismatch") as e:
        dl.download(dest, url, NAMES, log=None)
    assert NAMES[2] in str(e.value)
    got = sorted(p.name for p in (dest / "ds2").iterdir())
    assert got == sorted(f"{n}.gz" for n in NAMES[:2])  # the corrupted file was not saved
    # Same bytes as the shared copy's content, laid out the same way.
    for n in NAMES[:2]:
        got, want = (dest / "ds2" / f"{n}.gz").read_bytes(), (data_dir / "ds2" / f"{n}.gz").read_bytes()
        assert gzip.decompress(got) == gzip.decompress(want)
    assert "ds2/dataset-2_run_active_001.bvh.gz" in (dest / "splits" / "train.txt").read_text()
    # Fix upstream; the rerun skips what it has and fetches the rest.
    (root / NAMES[2]).write_bytes(gzip.decompress((data_dir / "ds2" / f"{NAMES[2]}.gz").read_bytes()))
    assert dl.download(dest, url, NAMES, log=None) == {"fetched": 1, "skipped": 2, "rejected": 0}


def test_catalogue_covers_the_dataset():
    cat = dl.catalogue()
    assert len(cat["sha256"]) == 962
    assert sum(len(v) for v in cat["splits"].values()) == 962
