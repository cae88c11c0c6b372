"""Master targets → one smooth target per slave cycle: resampled on the master's clock, low-passed, led.

Master samples do not arrive one per slave cycle. The master's loop and the slave's are not in step,
so a cycle sees zero, one or two new samples; a late packet arrives with the next; a real Touch adds
encoder quantisation (≈ 0.055 mm, 0.14 mm at the tool with the default scale). Taken as they come,
at 0.3 m/s a cycle that sees two samples asks the tool for a step of 0.6 mm instead of 0.3 — a
velocity error of 0.3 m/s for one millisecond, an acceleration of 300 m/s², which no arm follows.

So every accepted target (already in the robot base frame) is kept with its master timestamp, and
every slave cycle at time t the conditioner

1. **resamples** the targets at τ = t − δ̂ − D on the master's clock: δ̂ is the smallest transit time
   seen (the clocks' offset plus the fastest delivery; it snaps down to a faster packet and creeps
   up by :data:`OFFSET_CREEP` per second, so it follows a slower path), and D the allowance for
   packets later than that. Between the two targets around τ it interpolates linearly (positions)
   and by normalised linear interpolation of the quaternions (rotations; consecutive targets are
   close). Past the newest target it extrapolates at that target's velocity for up to
   ``max_extrapolation``, then holds.
2. **low-passes** the result with two first-order stages y ← y + k (u − y), k = 1 − exp(−Δt/T) for
   the Δt since the previous cycle: a critically damped second-order filter, on positions and on
   the quaternion's components (renormalised). Its delay at low frequency is 2 (1 − k)/k cycles.
3. **predicts** the filtered target ahead by the filter's own delay along its velocity (its change
   over Δt), which cancels that delay for a target moving steadily, and reports that velocity and
   angular velocity (base frame) for a caller that leads further by its own lag.

The conditioner's delay is then D (plus the curvature the filter rounds off); ``delay`` and
``time_constant`` state its budget. Positions are in metres, times in seconds.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from robots.numerics import quaternion

#: How fast δ̂, the smallest transit time, may grow when no packet is as fast any more (s per s).
OFFSET_CREEP = 1e-3
#: Targets kept (a ring buffer, oldest dropped): far more than the allowance needs at 1 kHz.
HISTORY = 64


@dataclass
class ConditionedTarget:
    """The cycle's target, refilled in place: position (m), rotation (3×3), velocity (m/s) and angular
    velocity (rad/s, base frame)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


class TargetConditioner:
    """See the module docstring. ``delay`` D and ``time_constant`` T (s) are its budget; ``dt`` the
    slave's cycle (s)."""

    def __init__(
        self,
        dt: float,
        delay: float = 0.002,
        time_constant: float = 0.001,
        max_extrapolation: float = 0.01,
    ) -> None:
        for name, value in (("dt", dt), ("delay", delay), ("time_constant", time_constant)):
            if not (math.isfinite(value) and value >= 0.0) or (name == "dt" and value == 0.0):
                raise ValueError(f"TargetConditioner.{name} must be a finite number ≥ 0 (s), got {value!r}")
        self.dt = float(dt)
        self.delay = float(delay)
        self.time_constant = float(time_constant)
        self.max_extrapolation = float(max_extrapolation)
        self._k = 1.0 - math.exp(-dt / time_constant) if time_constant > 0 else 1.0
        self._times: list[float] = []
        self._values: list[tuple[float, ...]] = []  # x, y, z, qw, qx, qy, qz per target
        self._offset = math.inf
        self._last_now = 0.0
        self._last_update = 0.0
        self._stage1: list[float] = []
        self._stage2: list[float] = []
        self._previous: list[float] = []
        self.output = ConditionedTarget()

    @property
    def filter_delay(self) -> float:
        """The low-pass's delay at low frequency (s): 2 (1 − k)/k cycles."""
        return 2.0 * (1.0 - self._k) / self._k * self.dt

    def reset(self, t_master: float, now: float, position: np.ndarray, rotation: np.ndarray) -> None:
        """Start over from one target (the pose at an engagement): until the next, the output is it."""
        value = _pack(position, rotation)
        self._times = [t_master]
        self._values = [value]
        self._offset = now - t_master
        self._last_now = self._last_update = now
        self._stage1 = list(value)
        self._stage2 = list(value)
        self._previous = list(value)

    def push(self, t_master: float, now: float, position: np.ndarray, rotation: np.ndarray) -> None:
        """Add the target of a master sample stamped ``t_master`` (master clock), received at ``now``
        (slave clock). Timestamps must increase (the sample gate refuses the others)."""
        if self._times and t_master <= self._times[-1]:
            return
        value = _pack(position, rotation, self._values[-1] if self._values else None)
        self._times.append(t_master)
        self._values.append(value)
        if len(self._times) > HISTORY:
            del self._times[0], self._values[0]
        self._offset = min(self._offset + OFFSET_CREEP * max(0.0, now - self._last_now), now - t_master)
        self._last_now = now

    def update(self, now: float) -> ConditionedTarget:
        """The target for the cycle at ``now``."""
        raw = self._resample(now - self._offset - self.delay)
        elapsed = now - self._last_update
        self._last_update = now
        if elapsed == self.dt or not elapsed > 0.0:
            elapsed, k = self.dt, self._k
        else:
            k = 1.0 - math.exp(-elapsed / self.time_constant) if self.time_constant > 0 else 1.0
        previous, stage1, stage2 = self._previous, self._stage1, self._stage2
        previous[:] = stage2
        for i in range(7):
            stage1[i] += k * (raw[i] - stage1[i])
            stage2[i] += k * (stage1[i] - stage2[i])
        rate = [(s - p) / elapsed for s, p in zip(stage2, previous, strict=True)]
        ahead = self.filter_delay
        led = [s + ahead * r for s, r in zip(stage2, rate, strict=True)]
        out = self.output
        out.position[:] = led[:3]
        out.velocity[:] = rate[:3]
        w, x, y, z = led[3:]
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        quaternion.to_matrix((w, x, y, z), out.rotation)
        # ω = 2 q̇ ⊗ q* (base frame) for a unit quaternion q.
        dw, dx, dy, dz = (r / norm for r in rate[3:])
        out.angular_velocity[:] = (
            2.0 * (-dw * x + dx * w - dy * z + dz * y),
            2.0 * (-dw * y + dx * z + dy * w - dz * x),
            2.0 * (-dw * z - dx * y + dy * x + dz * w),
        )
        return out

    def _resample(self, tau: float) -> tuple[float, ...]:
        times, values = self._times, self._values
        if tau <= times[0] or len(times) == 1:
            return values[0] if tau <= times[0] else values[-1]
        if tau >= times[-1]:
            # Late: extrapolate at the newest segment's rate for a while, then hold there.
            t0, t1 = times[-2], times[-1]
            s = min(tau - t1, self.max_extrapolation) / (t1 - t0)
            return _blend(values[-1], values[-2], -s)
        i = bisect.bisect_right(times, tau)
        t0, t1 = times[i - 1], times[i]
        return _blend(values[i - 1], values[i], (tau - t0) / (t1 - t0))


def _pack(
    position: np.ndarray, rotation: np.ndarray, near: tuple[float, ...] | None = None
) -> tuple[float, ...]:
    """(x, y, z, qw, qx, qy, qz), the quaternion in the hemisphere of ``near``'s (no sign flips)."""
    q = quaternion.from_matrix(rotation).tolist()
    if near is not None and q[0] * near[3] + q[1] * near[4] + q[2] * near[5] + q[3] * near[6] < 0.0:
        q = [-c for c in q]
    x, y, z = position.tolist()
    return (x, y, z, *q)


def _blend(a: tuple[float, ...], b: tuple[float, ...], s: float) -> tuple[float, ...]:
    """a + s (b − a), componentwise (the quaternion is renormalised downstream)."""
    return tuple(x + s * (y - x) for x, y in zip(a, b, strict=True))
