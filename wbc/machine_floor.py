"""What the machine alone does to a paced loop: the deadline misses a loop of pure busy work gets.

A loop paced exactly like the session's (:class:`~wbc.pacing.RateKeeper`, spinning) whose every
iteration only spins for a fixed ``work_s`` has no cache misses, allocation, system calls or Python
objects to blame: each of its deadline misses is the machine taking the core away (a hypervisor's
steal, an interrupt storm, another process). Run beside the session with the session's median work,
it is the floor the session's misses should be compared with. :func:`steal_seconds` reads the
hypervisor's steal time (Linux ``/proc/stat``) so both runs can say how much of it they suffered.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wbc.pacing import RateKeeper

_PROC_STAT = Path("/proc/stat")


def steal_seconds() -> float | None:
    """CPU time the hypervisor has given other guests, summed over this machine's cores (s), or None
    where the kernel does not report it. The 8th field of ``/proc/stat``'s ``cpu`` line, in clock ticks."""
    try:
        fields = _PROC_STAT.read_text().split("\n", 1)[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def steal_since(before: float | None) -> float | None:
    """The steal time since the :func:`steal_seconds` reading ``before`` (s; None if either is unknown)."""
    after = steal_seconds()
    return after - before if before is not None and after is not None else None


@dataclass(frozen=True)
class FloorRun:
    """The busy loop's deadline misses, its iterations over two periods (stalls), its work p99 (µs)
    and the steal time during it (s; None if unknown)."""

    cycles: int
    deadline_misses: int
    stalls: int
    work_p99_us: float
    steal_s: float | None


def run_floor(seconds: float, work_s: float, period: float = 1e-3) -> FloorRun:
    """Pace a loop at ``period`` for ``seconds``, each iteration spinning ``work_s`` (module docstring)."""
    if not 0 <= work_s < period:
        raise ValueError(f"work_s must be in [0, period), got {work_s}")
    cycles = int(round(seconds / period))
    clock = time.perf_counter
    steal_before = steal_seconds()
    pacer = RateKeeper(period, clock)
    for _ in range(cycles):
        end = clock() + work_s
        while clock() < end:
            pass
        pacer.wait()
    steal = steal_since(steal_before)
    work = np.asarray(pacer.work_s)
    stalls = int(np.count_nonzero(work > 2 * period))
    return FloorRun(cycles, pacer.misses, stalls, float(np.percentile(work, 99) * 1e6), steal)
