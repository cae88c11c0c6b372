"""Keeping a loop at its rate: spin (sleep only the part of a long period beyond ``SPIN_S``), count
deadline misses."""

from __future__ import annotations

import time
from collections.abc import Callable

#: Spin for the last this-long of each period and sleep only before it, so a 1 kHz loop never sleeps.
#: time.sleep overshoots by 50–100 µs, and on this VM a core that idles comes back with cold caches:
#: the paced session's cycle p99 fell from 948 to 494 µs and its deadline misses from 1981 to 127 in
#: 8 s when the loop spun instead of sleeping the first 800 µs of each period (the cost: one busy core).
SPIN_S = 2e-3


class RateKeeper:
    """Paces a loop at ``period`` seconds on ``clock``.

    :meth:`wait` returns when the next period starts. A cycle whose work ends after its deadline is a
    *deadline miss*: it is counted and the schedule restarts from now (no burst of catch-up cycles).
    ``work_s`` keeps each cycle's work time (from the start of its period to its call of :meth:`wait`).
    """

    def __init__(self, period: float, clock: Callable[[], float] = time.perf_counter) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.period = period
        self.clock = clock
        self.misses = 0
        self.work_s: list[float] = []
        self._start = clock()
        self.deadline = self._start + period

    def wait(self) -> None:
        now = self.clock()
        self.work_s.append(now - self._start)
        if now > self.deadline:
            self.misses += 1
            self._start = now
            self.deadline = now + self.period
            return
        remaining = self.deadline - now
        if remaining > SPIN_S:
            time.sleep(remaining - SPIN_S)
        while self.clock() < self.deadline:
            pass
        self._start = self.deadline
        self.deadline += self.period
