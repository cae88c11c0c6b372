"""The loop's pacer on a scripted clock: periods start on schedule, overruns are counted as deadline
misses and restart the schedule instead of bursting to catch up; the one loop driver's schedules;
the machine-floor loop on the real clock."""

from __future__ import annotations

import time

import pytest

from wbc.bench.machine_floor import calibrate_float_work, float_work, run_floor
from wbc.timing.loop import LoopResult, Schedule, run_loop
from wbc.timing.pacing import RateKeeper
from wbc.timing.steal import steal_seconds
from wbc.timing.stop import StopRequest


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
    work_s: list[float] = []
    pacer = RateKeeper(1e-3, clock=clock, after_work=work_s.append)
    starts = []
    for k in range(10):
        starts.append(clock.t)
        clock.work(1.5e-3 if k == 4 else 0.4e-3)  # cycle 4 overruns its period
        pacer.wait()
    assert pacer.misses == 1 and pacer.cycles == 10
    assert work_s[4] == pytest.approx(1.5e-3, abs=5e-6)
    assert max(work_s[:4] + work_s[5:]) == pytest.approx(0.4e-3, abs=5e-6)
    gaps = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    for k, gap in enumerate(gaps):
        if k == 4:
            assert gap == pytest.approx(1.5e-3, abs=5e-6)  # no wait after a miss
        else:
            assert gap == pytest.approx(1e-3, abs=5e-6)  # one period, not a burst of catch-up cycles


def test_idle_work_runs_in_the_slack_and_outside_the_work_time() -> None:
    """Idle work (a recorder flush) runs only when its budget is left before the deadline, after the
    work was timed; a cycle with too little slack skips it."""
    clock = ScriptedClock()
    work_s: list[float] = []
    idled: list[int] = []
    pacer = RateKeeper(
        1e-3, clock=clock, after_work=work_s.append, idle=lambda: idled.append(k) or clock.work(1e-4)
    )
    for k in range(6):
        clock.work(0.9e-3 if k == 2 else 0.4e-3)  # cycle 2 leaves 0.1 ms, under the 0.3 ms budget
        pacer.wait()
    assert idled == [0, 1, 3, 4, 5]
    assert pacer.misses == 0
    assert max(work_s) == pytest.approx(0.9e-3, abs=5e-6)  # the idle work is not in the work time


def test_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period must be positive"):
        RateKeeper(0.0)


def test_the_machine_floor_loop_counts_what_the_machine_costs_it() -> None:
    """The busy loop runs its cycles on the real clock: each spins its work (so its p99 is at least
    that), and its misses and stalls are consistent (a stall is a miss; at most one per cycle)."""
    floor = run_floor(0.3, 200e-6)
    assert floor.cycles == 300
    assert floor.work_p99_us >= 200.0
    assert 0 <= floor.stalls <= floor.deadline_misses <= floor.cycles
    assert floor.steal_s is None or floor.steal_s >= 0.0
    with pytest.raises(ValueError, match="work_s"):
        run_floor(0.1, 2e-3)
    with pytest.raises(ValueError, match="kind"):
        run_floor(0.1, 1e-4, kind="sleep")


def test_the_compute_floor_runs_fixed_float_work_scaled_to_the_time_asked() -> None:
    """The compute floor's work is a fixed float sum (0 + 0.5 + 1 + 1.5 = 3), its calibration grows
    with the time asked (four times the time, about four times the steps: more than twice, whatever
    the VM's speed between the two), and the loop counts its cycles and misses like the spin floor."""
    assert float_work(4) == 3.0
    assert calibrate_float_work(4e-4) > 2 * calibrate_float_work(1e-4)
    floor = run_floor(0.3, 200e-6, kind="compute")
    assert floor.kind == "compute" and floor.cycles == 300
    assert 0 < floor.work_median_us <= floor.work_p99_us
    assert 0 <= floor.stalls <= floor.deadline_misses <= floor.cycles


def test_steal_time_is_read_from_the_kernel() -> None:
    """On Linux the hypervisor's steal time is a non-decreasing count of seconds."""
    first = steal_seconds()
    if first is None:
        pytest.skip("this kernel does not report steal time")
    assert first >= 0.0 and steal_seconds() >= first


def test_the_loop_driver_keeps_each_schedule():
    """FREE steps back to back at start + k·period; RESTART and CATCH_UP keep real time; every schedule
    stops on the step's word (that cycle uncounted), on the cycle count and on a stop request."""
    seen = []
    result = run_loop(lambda k, now: seen.append(now) or k == 9, 1e-3, Schedule.FREE, start=2.0)
    assert result == LoopResult(9, 0) and seen == [2.0 + k * 1e-3 for k in range(10)]
    for schedule in (Schedule.RESTART, Schedule.CATCH_UP):
        times: list[float] = []
        result = run_loop(lambda k, now, times=times: times.append(now), 2e-3, schedule, cycles=50)
        assert result.cycles == 50
        span = times[-1] - times[0]
        # On the schedule, give or take the machine (cycle 0 may itself begin a little late).
        assert 49 * 2e-3 - 2e-3 <= span < 49 * 2e-3 + 0.05
    stop = StopRequest()
    stop.requested = True
    assert run_loop(lambda k, now: None, 1e-3, Schedule.RESTART, stop=stop).cycles == 0


def test_catch_up_runs_a_late_cycle_at_once_and_keeps_the_schedule():
    """A cycle that starts 5 periods late is followed by the missed ones back to back, so cycle k still
    begins at start + k·period from then on (the hand keeps wall-clock time)."""
    times = []

    def step(k: int, now: float) -> None:
        times.append(now)
        if k == 3:
            time.sleep(0.012)

    start = time.monotonic() + 0.01
    result = run_loop(step, 2e-3, Schedule.CATCH_UP, cycles=20, start=start)
    assert result.misses >= 4
    assert times[-1] == pytest.approx(start + 19 * 2e-3, abs=0.01)
