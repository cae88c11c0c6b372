"""A watchdog on an input stream: expired when it has not been fed for longer than a timeout."""

from __future__ import annotations

import math


class Watchdog:
    """Expired at ``now`` iff it was never fed or ``now > t_feed + timeout_s``.

    A trip is a transition from alive to expired, seen by :meth:`check`; ``trips`` counts them.
    Times are the caller's clock in seconds.
    """

    def __init__(self, timeout_s: float = 0.05) -> None:
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"timeout_s: must be finite and > 0, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self.reset()

    def reset(self) -> None:
        """Back to the state of a new watchdog: never fed (expired) and no trips."""
        self._deadline = -math.inf
        self._alive = False
        self.trips = 0

    def feed(self, now: float) -> None:
        """A valid input arrived at ``now``; the deadline becomes now + timeout_s."""
        if not math.isfinite(now):
            raise ValueError(f"now: must be finite, got {now!r}")
        self._deadline = now + self.timeout_s
        self._alive = True

    def check(self, now: float) -> bool:
        """True when expired at ``now``; counts a trip on the first check past the deadline."""
        expired = not now <= self._deadline
        if expired and self._alive:
            self._alive = False
            self.trips += 1
        return expired
