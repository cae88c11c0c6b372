"""The hypervisor's steal time: CPU time a virtual machine's cores spent running other guests.

Paced runs report it beside their deadline misses (``steal_s``): on a shared host the misses follow it.
"""

from __future__ import annotations

import os
from pathlib import Path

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
