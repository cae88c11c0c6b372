"""``teleop replay LOG --to mujoco|hebi``: a recorded run's joint references, played on an arm.

Four phases, one loop at the backend's period, on the package's loop driver
(:func:`~wbc.timing.loop.run_loop`: paced, or unpaced on a simulated arm):

1. **Ease-in.** A :class:`~wbc.control.smoothing.ReferenceSmoother` with reduced limits (``ease_scale``
   of the arm's velocity, acceleration and jerk), seeded from the *measured* state, moves the
   reference from where the arm is to the recording's first pose (arriving with its velocity): the
   start never jumps, however far the arm is from that pose.
2. **Playback.** The recording's q_ref, q̇_ref, q̈_ref (where the log lacks the last two, finite
   differences of q_ref), at its own timing: the sample in force at τ = time since playback began,
   counted in control periods (a deadline miss delays what follows by it rather than skipping
   samples, as the session's own loop does).
3. **Braked stop** (SIGINT/SIGTERM at any time, or the recording's end): a smoother at the arm's own
   limits is seeded with the reference state of the cycle and :meth:`~ReferenceSmoother.stop` brakes it
   to rest within the acceleration and jerk limits.
4. **Hold**, ``hold_s`` at the rest pose (PD + gravity compensation), then **release**: the backend is
   closed (MuJoCo: zero torque; HEBI: no more commands, the modules go limp after their command
   lifetime). Phases 3 and 4 are a parked arm's (:class:`~wbc.runtime.park.BrakeAndHold`).

Every phase goes through the torque layer (:class:`~wbc.control.torque.TorqueController`): MuJoCo gets
its torque; HEBI gets position and velocity set-points plus the feed-forward effort, as the controller
sends (:meth:`~wbc.control.torque.TorqueController.fill_command`). A log that could make the arm jump is
refused before anything moves (:func:`load_recording`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import ruckig

from robots.errors import ConfigurationError
from robots.interfaces import ArmCommand, ArmState, Backend
from robots.limits import JointLimits
from robots.model import RobotModel
from wbc.control.smoothing import ReferenceSmoother
from wbc.control.torque import TorqueController, TorqueSettings
from wbc.record.log import read_log
from wbc.runtime.arm_config import ArmConfig, check_measured_start, load_arm_config
from wbc.runtime.park import BrakeAndHold
from wbc.timing.loop import Schedule, run_loop

#: Default share of the arm's velocity, acceleration and jerk limits the ease-in may use.
DEFAULT_EASE_SCALE = 0.2
#: Default hold at rest under gravity compensation before the arm is released (s).
DEFAULT_HOLD_S = 0.5
#: A recorded velocity or acceleration may exceed the arm's limit by this factor before the log is refused
#: (the smoother keeps them within the limits; finite differences of a 1 kHz log are a little noisy).
LIMIT_TOLERANCE = 1.05
#: The phases, as recorded in the replay's own log (signal ``phase``).
EASE_IN, PLAYBACK, BRAKE, HOLD = 0, 1, 2, 3


class RecordingError(ConfigurationError):
    """The log cannot be replayed (missing, malformed, or it would drive the arm beyond its limits)."""


@dataclass(frozen=True)
class Recording:
    """Joint references to play: times ``t`` (s, from 0), ``q`` (rad), ``dq`` (rad/s), ``ddq`` (rad/s²),
    each ``(n, dof)`` but ``t``."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    @property
    def period(self) -> float:
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0


def load_recording(path: Path, limits: JointLimits) -> Recording:
    """The joint references of a run's MCAP log (:func:`wbc.record.log.read_log`), checked so that they
    cannot make the arm jump: ``t`` strictly increasing; q_ref finite and within the position limits;
    q̇_ref and q̈_ref (or, without them, the finite differences of q_ref) within the velocity limits
    and the accelerations each cycle allowed (``ddq_limit``; a log without it, the fixed limits),
    ×``LIMIT_TOLERANCE``. RecordingError names the first offending cycle, signal
    and joint."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"replay: no log at {path}")
    try:
        signals, _ = read_log(path)
    except Exception as error:  # the MCAP reader raises its own types on a corrupt file
        raise RecordingError(f"replay: {path} is not a readable MCAP log ({error})") from None
    for name in ("t", "q_ref"):
        if name not in signals:
            raise RecordingError(f"replay: {path} has no signal {name!r}")
    n, dof = len(signals["q_ref"]), limits.dof
    if n < 2:
        raise RecordingError(f"replay: {path} holds {n} cycles, nothing to play")
    t = signals["t"].reshape(-1)
    q = signals["q_ref"]
    if q.shape != (n, dof) or t.shape != (n,):
        raise RecordingError(f"replay: {path}: q_ref has shape {q.shape}, the arm has {dof} joints")
    _check_finite(t[:, None], "t", path)
    if not np.all(np.diff(t) > 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 1
        raise RecordingError(f"replay: {path}: t does not increase at cycle {k}")
    _check_finite(q, "q_ref", path)
    low, high = limits.position_lower, limits.position_upper
    outside = (q < low) | (q > high)
    if outside.any():
        k, j = np.argwhere(outside)[0]
        raise RecordingError(
            f"replay: {path}: q_ref[{k}] joint {j + 1} = {q[k, j]:.3f} rad is outside the limits "
            f"[{low[j]:.3f}, {high[j]:.3f}]"
        )
    dt = np.diff(t)[:, None]
    dq = signals.get("dq_ref")
    ddq = signals.get("ddq_ref")
    if dq is None:
        dq = np.vstack([np.diff(q, axis=0) / dt, np.zeros((1, dof))])
    if ddq is None:
        ddq = np.vstack([np.diff(dq, axis=0) / dt, np.zeros((1, dof))])
    # The accelerations the recording's own cycles allowed (what the torque gave), else the fixed ones.
    acceleration = signals.get("ddq_limit")
    if acceleration is None or acceleration.shape != (n, dof):
        acceleration = np.broadcast_to(limits.acceleration, (n, dof))
    velocity = np.broadcast_to(limits.velocity, (n, dof))
    for name, values, bound in (("dq_ref", dq, velocity), ("ddq_ref", ddq, acceleration)):
        if values.shape != (n, dof):
            raise RecordingError(f"replay: {path}: {name} has shape {values.shape}, expected {(n, dof)}")
        _check_finite(values, name, path)
        over = np.abs(values) > LIMIT_TOLERANCE * bound
        if over.any():
            k, j = np.argwhere(over)[0]
            raise RecordingError(
                f"replay: {path}: {name}[{k}] joint {j + 1} = {values[k, j]:.3f} exceeds the arm's "
                f"limit {bound[k, j]:.3f}"
            )
    # A position step the recorded velocity does not explain would still be a jump.
    step = np.abs(np.diff(q, axis=0)) > LIMIT_TOLERANCE * limits.velocity * dt + 1e-9
    if step.any():
        k, j = np.argwhere(step)[0]
        raise RecordingError(
            f"replay: {path}: q_ref joint {j + 1} steps {q[k + 1, j] - q[k, j]:.3f} rad between cycles "
            f"{k} and {k + 1}, faster than its velocity limit {limits.velocity[j]:.3f} rad/s"
        )
    return Recording(t - t[0], q.copy(), dq.copy(), ddq.copy())


def _check_finite(values: np.ndarray, name: str, path: Path) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise RecordingError(f"replay: {path}: {name}[{k}] joint {j + 1} is not a finite number")


@dataclass
class ReplayResult:
    """The replay's own record, one row per cycle (``t`` s from the start, ``phase``, the measured
    ``q``/``dq``, the reference ``q_ref``/``dq_ref``/``ddq_ref``, the ``tau`` sent) and its summary."""

    signals: dict[str, np.ndarray]
    metrics: dict[str, float | int | bool | None]


class _Trace:
    """The replay's per-cycle rows, in one preallocated table that grows by doubling."""

    NAMES = (("t", 1), ("phase", 1), ("q", 0), ("dq", 0), ("q_ref", 0), ("dq_ref", 0), ("ddq_ref", 0))

    def __init__(self, dof: int, capacity: int) -> None:
        self.widths = [(name, width or dof) for name, width in self.NAMES] + [("tau", dof)]
        self.table = np.empty((capacity, sum(w for _, w in self.widths)))
        self.unread = np.full(dof, np.nan)  # the measured state of a cycle whose read failed
        self.count = 0

    def add(self, t: float, phase: int, state: ArmState | None, q, dq, ddq, tau) -> None:
        if self.count == len(self.table):
            self.table = np.vstack([self.table, np.empty_like(self.table)])
        row = self.table[self.count]
        row[0], row[1] = t, phase
        measured = (state.q, state.dq) if state is not None else (self.unread, self.unread)
        np.concatenate((*measured, q, dq, ddq, tau), out=row[2:])
        self.count += 1

    def signals(self) -> dict[str, np.ndarray]:
        out, start = {}, 0
        for name, width in self.widths:
            out[name] = self.table[: self.count, start : start + width].copy()
            start += width
        return out


class _Replay:
    """The four phases of the module docstring as one loop step, ``step(k, now)``, for
    :func:`~wbc.timing.loop.run_loop`: cycle k's time is k·dt since the start, so a deadline miss
    delays what follows rather than skipping samples. The braked stop and the hold are
    :class:`~wbc.runtime.park.BrakeAndHold`'s, as a parked arm's."""

    def __init__(
        self,
        recording: Recording,
        backend: Backend,
        robot: RobotModel,
        position_command: bool,
        advance: Callable[[], object] | None,
        stop_requested: Callable[[], bool],
        ease_scale: float,
        hold_s: float,
        on_phase: Callable[[int], None] | None,
        torque: TorqueSettings | None,
    ) -> None:
        self.recording = recording
        self.backend = backend
        self.position_command = position_command
        self.advance = advance
        self.stop_requested = stop_requested
        self.on_phase = on_phase
        self.dt = dt = backend.dt
        self.limits = robot.limits
        self.hold_cycles = int(round(hold_s / dt))
        self.torque = TorqueController(robot, torque, dt=dt)
        self.command = ArmCommand(
            tau=np.zeros(robot.nq), q=np.full(robot.nq, np.nan), dq=np.full(robot.nq, np.nan)
        )
        self.trace = _Trace(robot.nq, int((recording.t[-1] + hold_s + 10.0) / dt) + 1)
        self.phase = -1
        state = backend.read()
        self.ease = ReferenceSmoother(dt, self.limits.scaled(ease_scale, ease_scale, ease_scale))
        self.ease.reset(state.q, state.dq)
        self.first_velocity = np.clip(recording.dq[0], -self.ease.limits.velocity, self.ease.limits.velocity)
        reference = self.ease.reference
        self.brake_from = (reference.q.copy(), reference.dq.copy(), reference.ddq.copy())
        self.ease_cycles: int | None = None  # the cycles the ease-in took, once done
        self.playback_start = 0  # the cycle playback began with
        self.sample = 0  # the recording's row in force
        self.played = 0
        self.stopped_by_request = False
        self.brake_start = 0
        self.brake_cycles = 0
        self.parking: BrakeAndHold | None = None

    def step(self, k: int, now: float) -> bool:
        """Cycle k (class docstring); True once the hold is over (that call sends nothing)."""
        if self.parking is None:
            if not self.stop_requested() and self._play(k):
                return False
            self._stop(k)
        parking = self.parking
        if parking.done:
            return True
        command = parking.next()
        self._announce(BRAKE if parking.rested <= 1 else HOLD)
        if parking.rested == 1:
            self.brake_cycles = k + 1 - self.brake_start
        reference = parking.reference
        self._send(k, parking.state, reference.q, reference.dq, reference.ddq, command)
        return False

    def _play(self, k: int) -> bool:
        """Ease in or play back in cycle k; False once the recording is over (nothing sent)."""
        if self.ease_cycles is None:
            self._announce(EASE_IN)
            reference = self.ease.update(self.recording.q[0], self.first_velocity)
            self._cycle(k, reference.q, reference.dq, reference.ddq)
            self.brake_from = (reference.q.copy(), reference.dq.copy(), reference.ddq.copy())
            if reference.result == ruckig.Result.Finished:
                self.ease_cycles = k + 1
                self.playback_start = k + 1
            return True
        recording = self.recording
        tau = (k - self.playback_start) * self.dt
        n = len(recording.t)
        while self.sample + 1 < n and recording.t[self.sample + 1] <= tau + 1e-12:
            self.sample += 1
        if tau > recording.t[-1] + 1e-12:
            return False
        self._announce(PLAYBACK)
        i = self.sample
        self._cycle(k, recording.q[i], recording.dq[i], recording.ddq[i])
        self.brake_from = (recording.q[i], recording.dq[i], recording.ddq[i])
        self.played += 1
        return True

    def _stop(self, k: int) -> None:
        """Brake at the arm's own limits from the reference state of the last cycle (module docstring)."""
        self.stopped_by_request = self.stop_requested()
        brake = ReferenceSmoother(self.dt, self.limits)
        brake.reset(*self.brake_from)
        self.brake_start = k
        self.parking = BrakeAndHold(
            brake.stop, self.torque, self.position_command, self.backend, self.hold_cycles
        )

    def _cycle(self, k: int, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> None:
        state = self.backend.read()
        command = self.torque.fill_command(self.command, self.position_command, q, dq, ddq, state.q, state.dq)
        self._send(k, state, q, dq, ddq, command)

    def _send(self, k: int, state: ArmState | None, q, dq, ddq, command: ArmCommand) -> None:
        self.backend.write(command)
        self.trace.add(k * self.dt, self.phase, state, q, dq, ddq, command.tau)
        if self.advance is not None:
            self.advance()

    def _announce(self, phase: int) -> None:
        if phase != self.phase:
            self.phase = phase
            if self.on_phase is not None:
                self.on_phase(phase)


def replay(
    recording: Recording,
    backend: Backend,
    robot: RobotModel,
    *,
    position_command: bool,
    advance: Callable[[], object] | None = None,
    paced: bool = True,
    stop_requested: Callable[[], bool] = lambda: False,
    ease_scale: float = DEFAULT_EASE_SCALE,
    hold_s: float = DEFAULT_HOLD_S,
    on_phase: Callable[[int], None] | None = None,
    torque: TorqueSettings | None = None,
) -> ReplayResult:
    """Play ``recording`` on ``backend`` (module docstring) and close it; returns the replay's record.

    ``position_command``: the backend closes its own position/velocity loops (HEBI). ``advance()`` steps
    a simulated backend by one period after each write. ``paced=False`` runs as fast as the machine
    allows (a simulated backend only: its time is its own). ``stop_requested()`` is polled every
    cycle; once true the arm brakes, holds and is released. ``on_phase(phase)`` is told each phase;
    ``torque`` the torque layer's settings (default: the controller's)."""
    if not (math.isfinite(ease_scale) and 0 < ease_scale <= 1):
        raise ValueError(f"ease_scale must be in (0, 1], got {ease_scale}")
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"hold_s must be ≥ 0 s, got {hold_s}")
    try:
        run = _Replay(
            recording,
            backend,
            robot,
            position_command,
            advance,
            stop_requested,
            ease_scale,
            hold_s,
            on_phase,
            torque,
        )
        loop = run_loop(run.step, run.dt, Schedule.RESTART if paced else Schedule.FREE)
    finally:
        backend.close()
    signals = run.trace.signals()
    playing = signals["phase"][:, 0] == PLAYBACK
    error = np.abs(signals["q"] - signals["q_ref"])[playing]
    dt = run.dt
    metrics = {
        "cycles": run.trace.count,
        "ease_in_s": run.ease_cycles * dt if run.ease_cycles is not None else None,
        "played_cycles": run.played,
        "recording_cycles": len(recording.t),
        "stopped_by_signal": run.stopped_by_request,
        "brake_s": run.brake_cycles * dt,
        "max_playback_joint_error_rad": float(error.max()) if error.size else None,
        "deadline_misses": loop.misses,
        "torque_saturated_cycles": run.torque.counters.saturated,
    }
    return ReplayResult(signals, metrics)


def replay_to(
    log: Path,
    target: str,
    out_dir: Path,
    robot: RobotModel,
    *,
    paced: bool = True,
    ease_scale: float = DEFAULT_EASE_SCALE,
    scenario=None,
    arm_config: ArmConfig | None = None,
    announce: Callable[[str], None] = print,
) -> ReplayResult:
    """``teleop replay LOG --to mujoco|hebi``: load and check the log, connect the arm (MuJoCo: the
    scenario's world, the arm at its q0; HEBI: :meth:`HebiBackend.connect` as ``arm_config`` says, None
    the packaged config), replay until done or
    SIGINT/SIGTERM, and write the replay's own log (``replay_<target>.mcap``) into ``out_dir``."""
    from sim.scenario import load_scenario
    from sim.world import MujocoWorld, Table
    from wbc.record.log import write_log
    from wbc.timing.stop import stop_on_signals

    recording = load_recording(log, robot.limits)
    scenario = scenario if scenario is not None else load_scenario(None)
    advance, torque = None, None
    if target == "mujoco":
        world = MujocoWorld(scenario.obstacles, table=Table())
        world.reset(np.array(scenario.robot.q0))
        arm, advance, position_command = world, world.step, False
    elif target == "hebi":
        from robots.devices.hebi import HebiBackend

        arm_config = arm_config if arm_config is not None else load_arm_config()
        arm, position_command, paced = HebiBackend.connect(**arm_config.connect_options()), True, True
        try:
            check_measured_start(arm.read().q, arm_config.obstacles)
        except BaseException:
            arm.close()
            raise
        torque = arm_config.settings.torque
    else:
        raise ValueError(f"unknown replay target {target!r}; use 'mujoco' or 'hebi'")
    names = {EASE_IN: "easing in to the first pose", PLAYBACK: "playing", BRAKE: "braking", HOLD: "holding"}
    with stop_on_signals() as stop:
        result = replay(
            recording,
            arm,
            robot,
            position_command=position_command,
            advance=advance,
            paced=paced,
            stop_requested=lambda: stop.requested,
            ease_scale=ease_scale,
            on_phase=lambda phase: announce(f"replay: {names[phase]}"),
            torque=torque,
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"replay_{target}.mcap"
    write_log(path, result.signals, result.metrics | {"log": str(log), "target": target})
    result.metrics["replay_log"] = str(path)
    return result
