"""Parking a real arm before its modules are released: at rest, under gravity compensation, user told.

A HEBI module whose commands stop goes limp after its command lifetime, wherever the arm is and however
fast it moves. So before a slave releases the arm (exit, signal, an exception in its loop, the master
gone), :func:`park` keeps commanding it, each period:

    q_set, q̇_set, q̈_ref = JointReference.brake()           braked to q̇ = q̈ = 0 within the
                                                            acceleration and jerk limits
    τ_ff = g(q) + M(q) q̈_ref + C(q, q̇_set) q̇_set + …       the torque layer's feed-forward effort

(the controller's own HOLD: the same braked reference and effort), until the reference is at rest
and has stayed there for ``settle_s``; at rest τ_ff is the gravity torque g(q) alone. Then it says so
in one line and returns; only then does the caller close the backend. When the arm's feedback is lost,
the effort is computed at the reference q instead of the measured one (the modules hold their own
position set-point). A torque-controlled backend (``position_command`` False) gets the torque layer's
full torque for the braked reference instead.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import ruckig

from robots.interfaces import ArmCommand, Backend
from robots.numerics.finite import all_finite
from wbc.control.controller import TeleopController
from wbc.timing.loop import Schedule, run_loop

#: Seconds the reference must stay at rest before the arm counts as parked.
SETTLE_S = 0.25
#: Most seconds parking may take (braking from full speed takes well under one).
TIMEOUT_S = 3.0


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
    """Brake ``backend`` to rest under gravity compensation (module docstring); then tell the user one
    line naming ``reason`` (``say``, default stderr). Never raises on a failing read; a failing write
    ends parking early (the arm can no longer be commanded) and is reported in the line."""
    say = say if say is not None else _to_stderr
    command = ArmCommand()
    torque, joint_reference = controller.torque, controller.joint_reference
    acceleration = controller.acceleration_limit.acceleration  # the torque's last word on it
    start = clock()
    cycles = failures = 0
    rest_since: float | None = None
    problem = ""

    def step(k: int, now: float) -> bool:
        nonlocal cycles, failures, rest_since, problem
        try:
            state = backend.read()
        except Exception:  # noqa: BLE001 — the feedback is gone: brake on the reference alone
            failures += 1
            state = None
        reference = joint_reference.brake(acceleration)
        measured = state is not None and all_finite(state.q) and all_finite(state.dq)
        if controller.position_command:
            q = state.q if measured else reference.q
            command.tau[:] = torque.feedforward_effort(q, reference.dq, reference.ddq)
            command.q[:] = reference.q
            command.dq[:] = reference.dq
        elif measured:
            command.tau[:] = torque.compute(state.q, state.dq, reference.q, reference.dq, reference.ddq)
        else:
            command.tau[:] = torque.feedforward_effort(reference.q, reference.dq, reference.ddq)
        try:
            backend.write(command)
        except Exception as error:  # noqa: BLE001 — nothing more can be commanded
            problem = f" (stopped early: the arm refused a command: {error})"
            return True
        cycles += 1
        at_rest = reference.result == ruckig.Result.Finished or not any(map(math.fabs, reference.dq))
        rest_since = (rest_since if rest_since is not None else now) if at_rest else None
        if rest_since is not None and now - rest_since >= settle_s:
            return True
        if now - start >= timeout_s:
            problem = f" (not at rest after {timeout_s:.1f} s)"
            return True
        return False

    run_loop(step, controller.dt, Schedule.RESTART, start=start, clock=clock)
    seconds = clock() - start
    report = ParkReport(cycles, seconds, rest_since is not None, failures)
    where = "at rest under gravity compensation" if report.at_rest else "braked under gravity compensation"
    lost = f", {failures} cycles without feedback" if failures else ""
    say(f"teleop: {reason}: arm parked {where} in {seconds:.2f} s{lost}{problem}; releasing the modules")
    return report


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
