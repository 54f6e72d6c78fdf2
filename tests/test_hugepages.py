"""moglow_jax.hugepages: the GLIBC_TUNABLES bookkeeping, and (where the machine supports it) that the tunable
really gives malloc'd memory huge pages and that the re-execution replaces the process."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from moglow_jax import hugepages

SRC = str(Path(__file__).resolve().parents[1] / "src")
names = st.sampled_from(["glibc.malloc.arena_max", "glibc.malloc.tcache_count", "glibc.pthread.rseq", "glibc.malloc.hugetlb"])
entries = st.lists(st.tuples(names, st.sampled_from(["0", "1", "2", "8"])), max_size=4)


@given(entries)
def test_with_tunable_adds_once_and_keeps_everything_else(pairs):
    before = ":".join(f"{n}={v}" for n, v in pairs)
    after = hugepages.with_tunable(before or None)
    parsed = [e.split("=", 1) for e in after.split(":")]
    # Every entry that was there is still there, in order, and at most one hugetlb entry was added.
    assert parsed[: len(pairs)] == [list(p) for p in pairs]
    explicit = [v for n, v in pairs if n == hugepages.TUNABLE]
    if explicit:
        assert len(parsed) == len(pairs)  # an explicit choice (even 0) is the user's
    else:
        assert parsed[len(pairs):] == [[hugepages.TUNABLE, "1"]]
        assert hugepages.active({"GLIBC_TUNABLES": after})
    assert hugepages.with_tunable(after) == after  # idempotent


def test_active_reads_the_value():
    assert not hugepages.active({})
    assert not hugepages.active({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=0"})
    assert hugepages.active({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1"})


def test_environment_off_removes_only_the_hugepage_tunable():
    env = {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1", "X": "y"}
    off = hugepages.environment(env, enable=False)
    assert off == {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2", "X": "y"}
    assert "GLIBC_TUNABLES" not in hugepages.environment({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"}, enable=False)
    assert hugepages.environment({hugepages.SWITCH: "0"}) == {hugepages.SWITCH: "0"}  # switched off: untouched


def test_thp_mode_and_support(tmp_path):
    f = tmp_path / "enabled"
    f.write_text("always [madvise] never\n")
    assert hugepages.thp_mode(str(f)) == "madvise"
    assert hugepages.thp_mode(str(tmp_path / "missing")) is None
    assert hugepages.supported("madvise", (2, 36), "Linux")
    assert hugepages.supported("always", (2, 35), "Linux")
    assert not hugepages.supported("never", (2, 36), "Linux")
    assert not hugepages.supported("madvise", (2, 34), "Linux")  # the tunable appeared in glibc 2.35
    assert not hugepages.supported("madvise", (2, 36), "Darwin")


needs_thp = pytest.mark.skipif(not hugepages.supported(), reason="needs Linux, glibc >= 2.35 and THP always/madvise")

# Allocates 256 MiB with the C library's malloc (not numpy, which advises huge pages on its own), touches
# every page and prints the process's AnonHugePages in kB.
PROBE = r"""
import ctypes, re
libc = ctypes.CDLL(None)
libc.malloc.restype = ctypes.c_void_p
n = 256 << 20
p = libc.malloc(ctypes.c_size_t(n))
ctypes.memset(p, 1, n)
print(re.search(r"AnonHugePages:\s+(\d+)", open("/proc/self/smaps_rollup").read()).group(1))
"""


@needs_thp
def test_tunable_gives_malloc_huge_pages():
    env = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES"}
    run = lambda e: int(subprocess.run([sys.executable, "-c", PROBE], env=e, capture_output=True, text=True, check=True).stdout)
    with_pages = run(hugepages.environment(env))
    if hugepages.thp_mode() == "madvise":  # with "always" every process gets them anyway
        assert run(env) < 64 << 10
    assert with_pages >= 96 << 10  # most of the 256 MiB in huge pages (some may stay small if memory is fragmented)


@needs_thp
def test_reexec_replaces_the_process_once():
    code = ("from moglow_jax import hugepages; import os; print('start', flush=True); "
            "hugepages.reexec_with_hugepages(); print(os.environ.get('GLIBC_TUNABLES'))")
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", hugepages.SWITCH)}
    env["PYTHONPATH"] = SRC
    run = lambda *args: subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True,
                                       check=True).stdout.split()
    assert run() == ["start", "None"]  # opt-in: nothing asked, nothing done
    # Asked for by the flag: the first image prints "start" and is replaced; the second prints "start" again.
    assert run("--hugepages") == ["start", "start", "glibc.malloc.hugetlb=1"]
    env[hugepages.SWITCH] = "1"
    assert run() == ["start", "start", "glibc.malloc.hugetlb=1"]
    env[hugepages.SWITCH] = "0"  # refused: the flag does nothing
    assert run("--hugepages") == ["start", "None"]
