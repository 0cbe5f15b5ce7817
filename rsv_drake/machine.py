"""The machine a figure was measured on, and the code that computed it, for benchmark output and
study reports.

Wall times depend on the machine, and so do results at their last bits: numba and OpenBLAS compile
for the CPU's vector unit, so the same code rounds differently on an AVX-512 and an AVX2 core
(measured: the oracle ablation's "both" SD was 0.00952 ml on an Intel Xeon and 0.009508 ml on an
AMD EPYC, both with 2 cores). Every measured figure therefore carries :func:`machine_info`.

``platform.processor()`` is empty or just ``x86_64`` on Linux, so the CPU model and its widest
vector extension come from ``/proc/cpuinfo`` (:func:`parse_cpuinfo`), falling back to
``platform`` elsewhere. Package versions come from the installed distributions' metadata, so
describing the machine imports neither torch nor drake.
"""

from __future__ import annotations

import os
import platform
from functools import lru_cache
from importlib import metadata
from pathlib import Path

# Widest first. x86: AVX-512 foundation, AVX2, AVX, SSE4.2; Arm: SVE, Advanced SIMD (NEON).
_VECTOR_ISA = ("avx512f", "avx2", "avx", "sse4_2", "sve", "asimd")
_PACKAGES = ("numpy", "torch", "drake", "numba", "scipy")


def parse_cpuinfo(text: str) -> tuple[str | None, str | None]:
    """The CPU model and its widest vector extension from ``/proc/cpuinfo`` text.

    Returns:
        (model name or None, one of ``avx512f``, ``avx2``, ``avx``, ``sse4_2``, ``sve``,
        ``asimd`` or None). Only the first processor's entry is read.
    """
    model = None
    flags: set[str] = set()
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if model is not None or flags:
                break  # a blank line ends the first processor's entry
            continue
        key = key.strip().lower()
        if key in ("model name", "cpu model", "hardware") and model is None:
            model = " ".join(value.split()) or None
        elif key in ("flags", "features") and not flags:
            flags = set(value.split())
    isa = next((f for f in _VECTOR_ISA if f in flags), None)
    return model, isa


def _memory_gib() -> float | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (AttributeError, OSError, ValueError):
        return None


def usable_cpus() -> int:
    """The CPUs this process may run on: its affinity mask (what a batch scheduler's allocation,
    ``taskset`` or a container's cpuset leaves it), not ``os.cpu_count()``, which counts the
    whole machine and would oversubscribe an allocation. At least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity API (macOS, Windows)
        return os.cpu_count() or 1


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine_info(cpuinfo: str | Path = "/proc/cpuinfo") -> dict:
    """Facts about this machine that a measured figure depends on (JSON-able).

    Keys: ``cpu`` (model), ``vector_isa``, ``cpu_count``, ``usable_cpus`` (this process's
    affinity, what a pool of "all cores" gets), ``memory_gib``, ``system``, ``python``,
    ``packages`` (name -> version, None when not installed) and ``load_average`` (1, 5 and
    15 min; other processes on the cores inflate wall times).
    """
    try:
        model, isa = parse_cpuinfo(Path(cpuinfo).read_text(errors="replace"))
    except OSError:
        model, isa = None, None
    return {
        "cpu": model or platform.processor() or platform.machine() or None,
        "vector_isa": isa,
        "cpu_count": os.cpu_count(),
        "usable_cpus": usable_cpus(),
        "memory_gib": None if (m := _memory_gib()) is None else round(m, 1),
        "system": f"{platform.system()} {platform.release()} {platform.machine()}",
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in _PACKAGES},
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


@lru_cache(maxsize=1)
def _this_cpu_tag() -> str:
    # once per process: run_job tags every result, and the CPU does not change under it
    return cpu_tag(machine_info())


def cpu_tag(info: dict | None = None) -> str:
    """The CPU model and its vector unit, e.g. ``AMD EPYC (AVX2)``: what decides a result's last
    bits (stored with every study job's result, so a store filled on several machines says so)."""
    if info is None:
        return _this_cpu_tag()
    cpu = info.get("cpu") or "unknown CPU"
    if info.get("vector_isa"):
        cpu += f" ({info['vector_isa'].upper().replace('AVX512F', 'AVX-512')})"
    return cpu


@lru_cache(maxsize=1)
def code_version() -> str:
    """The code that computes, e.g. ``0.1.0+g1a2b3c4`` (``.dirty`` with uncommitted changes to
    tracked files), or the bare package version outside a git checkout. Read once per process:
    a worker keeps the code it imported, whatever the checkout does afterwards."""
    import subprocess

    from rsv_drake import __version__

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return __version__
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+g{head.stdout.strip()}" + (".dirty" if dirty else "")


def describe_machine(info: dict | None = None) -> str:
    """One line for a log or a report, e.g. ``AMD EPYC (AVX2), 2 CPUs, 23.4 GiB, Python 3.11.7,
    load average 0.15``."""
    m = machine_info() if info is None else info
    parts = [cpu_tag(m), f"{m.get('usable_cpus') or m.get('cpu_count') or '?'} CPUs"]
    if m.get("memory_gib"):
        parts.append(f"{m['memory_gib']:g} GiB")
    parts.append(f"Python {m.get('python', '?')}")
    if m.get("load_average"):
        parts.append(f"load average {m['load_average'][0]:.2f}")
    return ", ".join(parts)
