"""Parking a real arm before its modules are released: at rest, under gravity compensation, user told.

A HEBI module whose commands stop goes limp after its command lifetime, wherever the arm is and however
fast it moves. So before a slave releases the arm (exit, signal, an exception in its loop, the master
gone), :func:`park` keeps commanding it, each period:

    q_set, q̇_set, q̈_ref = JointReference.brake()           braked to q̇ = q̈ = 0 within the
                                                            acceleration and jerk limits
    τ_ff = g(q) + M(q) q̈_ref + C(q, q̇_set) q̇_set + …       the torque layer's feed-forward effort

(the controller's own HOLD: the same braked reference and effort), until the reference is at rest,
and then holds it exactly there (q̇_ref = q̈_ref = 0, so τ_ff is the gravity torque g(q) alone) for
``settle_s``. Then it says so in one line and returns; only then does the caller close the backend.
When the arm's feedback is lost, the effort is computed at the reference q instead of the measured one
(the modules hold their own position set-point). A torque-controlled backend (``position_command``
False) gets the torque layer's full torque for the braked reference instead
(:meth:`~wbc.control.torque.TorqueController.fill_command`).

The braking and holding is :class:`BrakeAndHold`, one cycle per call, so that another loop can end the
same way: a replay brakes its recording's reference with it (:mod:`wbc.runtime.replay`).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import ruckig

from robots.interfaces import ArmCommand, ArmState, Backend
from robots.numerics.finite import all_finite
from wbc.control.controller import TeleopController
from wbc.control.smoothing import SmoothedReference
from wbc.control.torque import TorqueController
from wbc.timing.loop import Schedule, run_loop

#: Seconds the reference must stay at rest before the arm counts as parked.
SETTLE_S = 0.25
#: Most seconds parking may take (braking from full speed takes well under one).
TIMEOUT_S = 3.0


class BrakeAndHold:
    """Brake a joint reference to rest, then hold it there for ``hold_cycles``, one cycle per
    :meth:`next`: read the arm, take the next braked (or held) reference, fill the command; the caller
    writes it.

    ``brake()`` steps the reference's own brake by one cycle (:meth:`JointReference.brake
    <wbc.control.reference.JointReference.brake>`, :meth:`ReferenceSmoother.stop
    <wbc.control.smoothing.ReferenceSmoother.stop>`). The reference is at rest once the brake reports
    ruckig's Finished or a zero velocity (a failed brake stops at once); the cycle that brings it there
    is the brake's last, and the next ``hold_cycles`` hold exactly that q with q̇ = q̈ = 0. A failing
    read is counted (:attr:`feedback_failures`) and the cycle commands on the reference alone."""

    def __init__(
        self,
        brake: Callable[[], SmoothedReference],
        torque: TorqueController,
        position_command: bool,
        backend: Backend,
        hold_cycles: int,
    ) -> None:
        self._brake = brake
        self.torque = torque
        self.position_command = position_command
        self.backend = backend
        self.hold_cycles = hold_cycles
        n = torque.n
        self.command = ArmCommand(tau=np.zeros(n), q=np.full(n, np.nan), dq=np.full(n, np.nan))
        self._held = SmoothedReference(np.zeros(n), np.zeros(n), np.zeros(n))
        #: The reference commanded in the latest cycle, and the arm's state read in it (None: not read).
        self.reference: SmoothedReference = self._held
        self.state: ArmState | None = None
        #: Cycles at rest so far (the braking cycle that arrived there included).
        self.rested = 0
        self.feedback_failures = 0

    @property
    def at_rest(self) -> bool:
        return self.rested > 0

    @property
    def done(self) -> bool:
        """At rest and held there for ``hold_cycles``."""
        return self.rested > self.hold_cycles

    def next(self) -> ArmCommand:
        """One cycle's command (class docstring); a buffer refilled on every call."""
        try:
            self.state = state = self.backend.read()
        except Exception:  # noqa: BLE001 — the feedback is gone: brake on the reference alone
            self.feedback_failures += 1
            self.state = state = None
        if self.rested:
            reference = self._held
            self.rested += 1
        else:
            reference = self._brake()
            if reference.result == ruckig.Result.Finished or not any(map(math.fabs, reference.dq)):
                self._held.q[:] = reference.q
                self.rested = 1
        self.reference = reference
        measured = state is not None and all_finite(state.q) and all_finite(state.dq)
        q, dq = (state.q, state.dq) if measured else (None, None)
        return self.torque.fill_command(
            self.command, self.position_command, reference.q, reference.dq, reference.ddq, q, dq
        )


@dataclass(frozen=True)
class ParkReport:
    """How parking went: cycles commanded, seconds taken, whether the reference came to rest, and
    the cycles in which the arm's feedback could not be read."""

    cycles: int
    seconds: float
    at_rest: bool
    feedback_failures: int


def park(
    controller: TeleopController,
    backend: Backend,
    reason: str,
    settle_s: float = SETTLE_S,
    timeout_s: float = TIMEOUT_S,
    say: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> ParkReport:
    """Brake ``backend`` to rest under gravity compensation (module docstring), paced at the controller's
    period; then tell the user one line naming ``reason`` (``say``, default stderr). Never raises on a
    failing read; a failing write ends parking early (the arm can no longer be commanded) and is
    reported in the line."""
    say = say if say is not None else _to_stderr
    acceleration = controller.acceleration_limit.acceleration  # the torque's last word on it
    joint_reference = controller.joint_reference
    parking = BrakeAndHold(
        lambda: joint_reference.brake(acceleration),
        controller.torque,
        controller.position_command,
        backend,
        hold_cycles=round(settle_s / controller.dt),
    )
    start = clock()
    cycles = 0
    problem = ""

    def step(k: int, now: float) -> bool:
        nonlocal cycles, problem
        command = parking.next()
        try:
            backend.write(command)
        except Exception as error:  # noqa: BLE001 — nothing more can be commanded
            problem = f" (stopped early: the arm refused a command: {error})"
            return True
        cycles += 1
        if parking.done:
            return True
        if now - start >= timeout_s:
            problem = f" (not at rest after {timeout_s:.1f} s)"
            return True
        return False

    run_loop(step, controller.dt, Schedule.RESTART, start=start, clock=clock)
    seconds = clock() - start
    report = ParkReport(cycles, seconds, parking.at_rest, parking.feedback_failures)
    where = "at rest under gravity compensation" if report.at_rest else "braked under gravity compensation"
    lost = f", {report.feedback_failures} cycles without feedback" if report.feedback_failures else ""
    say(f"teleop: {reason}: arm parked {where} in {seconds:.2f} s{lost}{problem}; releasing the modules")
    return report


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
