"""Device selection: CUDA when present (``auto``), else CPU; and how many CPU threads to use now."""

from __future__ import annotations

import logging
import os
import time

import torch

from aceslam.errors import ConfigError

log = logging.getLogger(__name__)


def resolve_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for but no CUDA device is available")
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"unknown device {name!r}")
    return torch.device(name)


def _cpu_ticks() -> tuple[int, int] | None:
    """Machine-wide (busy, total) clock ticks since boot from ``/proc/stat``; None off Linux."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    total = sum(fields[:8])  # user..steal (guest time is already inside user)
    return total - idle, total


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def free_cpus(sample_s: float = 0.1) -> int:
    """CPUs of :func:`usable_cpus` that other processes are not keeping busy now (at least 1).

    Samples the machine-wide busy time over ``sample_s`` seconds, minus this process's own. Why it
    matters: torch's intra-op threads spin while they wait for each other, so two threads on a
    core another process keeps busy run ~40× slower, not 2× (docs/design.md#threads).
    """
    usable = usable_cpus()
    before, own_before = _cpu_ticks(), time.process_time()
    if before is None:
        return usable
    time.sleep(sample_s)
    after, own_after = _cpu_ticks(), time.process_time()
    assert after is not None
    busy, total = after[0] - before[0], after[1] - before[1]
    if total <= 0:
        return usable
    online = max(1, os.cpu_count() or 1)
    busy_cpus = online * busy / total - (own_after - own_before) / sample_s
    free = max(1, min(usable, round(usable - max(0.0, busy_cpus))))
    log.debug("CPUs: %d usable, %.2f busy with other work -> %d threads", usable, busy_cpus, free)
    return free


def cpu_threads(requested: int | None) -> int:
    """Torch intra-op threads for heavy CPU work: ``requested``, else the free CPUs now, never more
    than torch's own setting (``OMP_NUM_THREADS`` / ``torch.set_num_threads`` win)."""
    if requested is not None:
        return requested
    return min(max(1, torch.get_num_threads()), free_cpus())
