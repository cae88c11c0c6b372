"""What the twin's hardware is: its sensors, how they read, how late a command lands, what it carries.

The twin is the real kit by default. The A-2085-06 has no wrist force sensor, so by default the twin
has none either: its :attr:`~robots.interfaces.ArmState.wrench` is NaN and the controller must
estimate contact from the joint efforts. Those efforts are read the way the modules read them,
through their springs (:mod:`sim.effort_sensor`), with noise. A command reaches the joints
``actuation_delay_s`` after it is written, as one crossing the modules' Ethernet and their firmware's
cycle does. And the tool may carry a payload (:class:`robots.payload.Payload`) the twin's physics
hold, whether or not the controller is told of it.

:meth:`KitSpec.ideal` is the other end: a wrist sensor, exact efforts, no delay — for tests that
check a stage against ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from robots.payload import Payload


@dataclass(frozen=True)
class KitSpec:
    """The twin's hardware (module docstring).

    ``wrist_sensor``: the tool has a force/torque sensor. ``effort_sensing``: efforts are read through
    the modules' springs (else exactly). ``effort_noise``: the efforts' noise (N·m, one number or one per
    joint; None: each joint's own, :attr:`robots.arms.spec.ArmSpec.springs`). ``actuation_delay_s``: how long
    a written command takes to act (s; rounded to whole control periods; None: the arm's own,
    :attr:`robots.arms.spec.ArmSpec.actuation_delay_s`). ``payload``: what the tool carries. ``seed``: the
    noise and the calibration errors.
    """

    wrist_sensor: bool = False
    effort_sensing: bool = True
    effort_noise: float | tuple[float, ...] | None = None
    actuation_delay_s: float | None = None
    payload: Payload | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        delay = self.actuation_delay_s
        if delay is not None and not (math.isfinite(delay) and 0.0 <= delay <= 0.1):
            raise ValueError(f"actuation delay must be within [0, 100] ms, got {self.actuation_delay_s} s")
        noise = self.effort_noise
        if noise is not None:
            values = list(noise) if isinstance(noise, Sequence) else [noise]
            if not all(isinstance(v, int | float) and math.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"effort noise must be finite and ≥ 0 N·m, got {noise!r}")

    @classmethod
    def ideal(cls, payload: Payload | None = None) -> KitSpec:
        """A twin that measures what it does exactly: a wrist sensor, exact efforts, no delay."""
        return cls(wrist_sensor=True, effort_sensing=False, actuation_delay_s=0.0, payload=payload)

    def delay_cycles(self, dt: float, arm_delay_s: float) -> int:
        """The actuation delay in whole control periods of ``dt`` seconds (``arm_delay_s``, the arm's
        own, when the kit leaves it open)."""
        delay = self.actuation_delay_s if self.actuation_delay_s is not None else arm_delay_s
        return int(round(delay / dt))
