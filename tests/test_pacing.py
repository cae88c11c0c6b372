"""The loop's pacer on a scripted clock: periods start on schedule, overruns are counted as deadline
misses and restart the schedule instead of bursting to catch up."""

from __future__ import annotations

import pytest

from wbc.pacing import RateKeeper


class ScriptedClock:
    """A clock that the loop's work advances by hand and that each reading advances by 1 µs (a spin)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t

    def work(self, seconds: float) -> None:
        self.t += seconds


def test_periods_start_on_schedule_and_overruns_are_counted() -> None:
    clock = ScriptedClock()
    pacer = RateKeeper(1e-3, clock=clock)
    starts = []
    for k in range(10):
        starts.append(clock.t)
        clock.work(1.5e-3 if k == 4 else 0.4e-3)  # cycle 4 overruns its period
        pacer.wait()
    assert pacer.misses == 1
    assert pacer.work_s[4] == pytest.approx(1.5e-3, abs=5e-6)
    assert max(pacer.work_s[:4] + pacer.work_s[5:]) == pytest.approx(0.4e-3, abs=5e-6)
    gaps = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    for k, gap in enumerate(gaps):
        if k == 4:
            assert gap == pytest.approx(1.5e-3, abs=5e-6)  # no wait after a miss
        else:
            assert gap == pytest.approx(1e-3, abs=5e-6)  # one period, not a burst of catch-up cycles


def test_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period must be positive"):
        RateKeeper(0.0)
