"""What the machine alone does to a paced loop: the deadline misses of loops of fixed, trivial work.

Two floors, each paced exactly like the session's loop (:class:`~wbc.timing.pacing.RateKeeper`, spinning),
each iteration doing a fixed ``work_s`` of work with no cache misses, allocation, system calls or
Python objects to blame:

- ``spin``: the work is spinning on the clock until ``work_s`` has passed. However slowly the core
  runs, the iteration takes ``work_s``; each miss is the machine *taking the core away* (a
  hypervisor's steal, an interrupt storm, another process).
- ``compute``: the work is a fixed count of interpreter float operations, calibrated just before the
  run to take ``work_s``. It also misses when the core *runs slower* than at calibration (a busy
  sibling hyperthread on the host, a lower clock, memory contention), as the session's own work does.

Run beside the session with the session's median work, they bound from below what its misses can
be. :func:`~wbc.timing.steal.steal_seconds` reads the hypervisor's steal time (Linux ``/proc/stat``)
so the runs can say how much of it they suffered.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wbc.timing.pacing import RateKeeper
from wbc.timing.steal import steal_seconds, steal_since

#: The floors :func:`run_floor` can run (module docstring).
FLOOR_KINDS = ("spin", "compute")


@dataclass(frozen=True)
class FloorRun:
    """A floor loop's kind, its deadline misses, its iterations over two periods (stalls), its work
    median and p99 (µs) and the steal time during it (s; None if unknown)."""

    kind: str
    cycles: int
    deadline_misses: int
    stalls: int
    work_median_us: float
    work_p99_us: float
    steal_s: float | None


def float_work(steps: int) -> float:
    """A fixed amount of interpreter work: ``steps`` float multiply-adds, no memory and no calls."""
    total = 0.0
    for i in range(steps):
        total += i * 0.5
    return total


def calibrate_float_work(work_s: float, clock: Callable[[], float] = time.perf_counter) -> int:
    """The step count of :func:`float_work` that takes ``work_s`` on this core now (from the fastest of
    five timings of 10,000 steps: the machine's undisturbed speed)."""
    probe = 10_000
    fastest = math.inf
    for _ in range(5):
        start = clock()
        float_work(probe)
        fastest = min(fastest, clock() - start)
    return max(1, round(probe * work_s / fastest))


def run_floor(seconds: float, work_s: float, period: float = 1e-3, kind: str = "spin") -> FloorRun:
    """Pace a loop at ``period`` for ``seconds``, each iteration doing ``work_s`` of ``kind`` work."""
    if not 0 <= work_s < period:
        raise ValueError(f"work_s must be in [0, period), got {work_s}")
    if kind not in FLOOR_KINDS:
        raise ValueError(f"kind must be one of {FLOOR_KINDS}, got {kind!r}")
    cycles = int(round(seconds / period))
    clock = time.perf_counter
    steps = calibrate_float_work(work_s, clock) if kind == "compute" and work_s > 0 else 0
    steal_before = steal_seconds()
    work = np.zeros(cycles)
    pacer = RateKeeper(period, clock, after_work=lambda seconds: work.__setitem__(pacer.cycles - 1, seconds))
    for _ in range(cycles):
        if kind == "compute":
            float_work(steps)
        else:
            end = clock() + work_s
            while clock() < end:
                pass
        pacer.wait()
    steal = steal_since(steal_before)
    stalls = int(np.count_nonzero(work > 2 * period))
    return FloorRun(
        kind,
        cycles,
        pacer.misses,
        stalls,
        float(np.median(work) * 1e6),
        float(np.percentile(work, 99) * 1e6),
        steal,
    )
