"""Transparent huge pages for XLA's CPU buffers (Linux with glibc >= 2.35).

Why: on the CPU, XLA allocates each large buffer of a compiled step (activations, the residuals the backward pass
reads) with ``malloc``, which maps fresh memory for it; the kernel then faults in and zeroes every 4 KiB page on
first touch, on every training step. glibc's tunable
``glibc.malloc.hugetlb=1`` makes ``malloc`` ask for transparent huge pages (``madvise(MADV_HUGEPAGE)``): 2 MiB
pages, 512 times fewer faults. Results do not change (same arithmetic, same buffers); only the page size does.
The gain is measured in ``benchmarks/README.md`` (a few per cent per training step on the CPU).

It is opt-in. glibc reads tunables once, when a process starts, so the setting must be in the environment before
Python starts:

* ``moglow-jax train --hugepages`` (or ``MOGLOW_JAX_HUGEPAGES=1`` for any ``moglow-jax`` command) re-executes
  the command once with it (:func:`reexec_with_hugepages`);
* :func:`environment` gives an environment with it for subprocesses (the benchmark harness uses it);
* in your own scripts: ``export GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` before ``python``.

It applies only where it can: Linux, glibc >= 2.35, and transparent huge pages in mode ``always`` or
``madvise`` (``/sys/kernel/mm/transparent_hugepage/enabled``); elsewhere every function here is a no-op.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import Mapping, Sequence

TUNABLE = "glibc.malloc.hugetlb"
#: ``1``: every ``moglow-jax`` command asks for huge pages; ``0``: never, not even in :func:`environment`.
SWITCH = "MOGLOW_JAX_HUGEPAGES"
#: The command-line flag that asks for them.
FLAG = "--hugepages"
THP_MODE_FILE = "/sys/kernel/mm/transparent_hugepage/enabled"


def thp_mode(path: str = THP_MODE_FILE) -> str | None:
    """The kernel's transparent-huge-page mode (``always``, ``madvise`` or ``never``), None if unknown."""
    try:
        text = open(path).read()
    except OSError:
        return None
    for word in text.split():
        if word.startswith("[") and word.endswith("]"):
            return word[1:-1]
    return None


def glibc_version() -> tuple[int, int] | None:
    """``(major, minor)`` of the C library if it is glibc, else None."""
    lib, version = platform.libc_ver()
    if lib != "glibc":
        return None
    try:
        major, minor = version.split(".")[:2]
        return int(major), int(minor)
    except ValueError:
        return None


def supported(mode: str | None = None, glibc: tuple[int, int] | None = None, system: str | None = None) -> bool:
    """Whether this machine can use the tunable (arguments default to this machine's values)."""
    system = platform.system() if system is None else system
    if system != "Linux":
        return False
    glibc = glibc_version() if glibc is None else glibc
    mode = thp_mode() if mode is None else mode
    return glibc is not None and glibc >= (2, 35) and mode in ("always", "madvise")


def _entries(tunables: str | None) -> list[tuple[str, str, str]]:
    """The non-empty ``name=value`` entries of a ``GLIBC_TUNABLES`` string as ``(entry, name, value)``."""
    return [(e, *e.split("=", 1)) if "=" in e else (e, e, "") for e in (tunables or "").split(":") if e]


def with_tunable(tunables: str | None) -> str:
    """``GLIBC_TUNABLES`` with ``glibc.malloc.hugetlb=1`` added; an explicit ``glibc.malloc.hugetlb`` setting
    already there (any value) is kept, as are all other tunables."""
    entries = _entries(tunables)
    kept = [e for e, _, _ in entries]
    if any(name == TUNABLE for _, name, _ in entries):
        return ":".join(kept)
    return ":".join([*kept, f"{TUNABLE}=1"])


def active(environ: Mapping[str, str] | None = None) -> bool:
    """Whether ``environ`` (default: this process's) asks glibc for huge pages."""
    environ = os.environ if environ is None else environ
    return any(name == TUNABLE and value not in ("", "0") for _, name, value in _entries(environ.get("GLIBC_TUNABLES")))


def wanted(environ: Mapping[str, str] | None = None, argv: Sequence[str] = ()) -> bool:
    """Whether a ``moglow-jax`` command should re-execute itself with huge pages: asked for (``--hugepages`` in
    ``argv`` or ``MOGLOW_JAX_HUGEPAGES=1``), not refused (``MOGLOW_JAX_HUGEPAGES=0``), and supported here."""
    environ = os.environ if environ is None else environ
    asked = environ.get(SWITCH) == "1" or FLAG in argv
    return asked and environ.get(SWITCH) != "0" and supported()


def environment(environ: Mapping[str, str] | None = None, enable: bool = True) -> dict[str, str]:
    """A copy of ``environ`` (default: ``os.environ``) for a child process: with the tunable added when ``enable``
    and this machine supports it, with any huge-page tunable removed when not ``enable``."""
    env = dict(os.environ if environ is None else environ)
    if enable and env.get(SWITCH) != "0" and supported():
        env["GLIBC_TUNABLES"] = with_tunable(env.get("GLIBC_TUNABLES"))
    elif not enable and "GLIBC_TUNABLES" in env:
        kept = [e for e, name, _ in _entries(env["GLIBC_TUNABLES"]) if name != TUNABLE]
        if kept:
            env["GLIBC_TUNABLES"] = ":".join(kept)
        else:
            del env["GLIBC_TUNABLES"]
    return env


def reexec_with_hugepages(argv: Sequence[str] | None = None, force: bool = False) -> None:
    """Replace this process by the same command with the tunable set, if it is wanted (:func:`wanted` on
    ``sys.argv``, or ``force``) and not yet set.

    Call it first thing in a program's entry point, before anything allocates much: the process image is
    replaced (same PID, same open files), so nothing done before the call survives. Returns when there is
    nothing to do (already set, not asked for, turned off with ``MOGLOW_JAX_HUGEPAGES=0``, or not supported here)
    or when the interpreter cannot be re-executed.
    """
    asked = (force and os.environ.get(SWITCH) != "0" and supported()) or wanted(argv=sys.argv[1:])
    if active() or not asked or not sys.executable:
        return
    argv = list(sys.orig_argv if argv is None else argv)
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(sys.executable, argv, environment())
    except OSError:  # an interpreter that cannot be re-executed: go on with the system's pages
        return
