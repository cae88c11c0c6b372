"""``teleop replay LOG --to mujoco|hebi``: a recorded run's joint references, played on an arm.

Four phases, one paced loop at the backend's period:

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
   lifetime).

Every phase goes through the torque layer (:class:`~wbc.control.torque.TorqueController`): MuJoCo gets
its torque; HEBI gets position and velocity set-points plus the feed-forward effort, as
``TeleopController(position_command=True)`` sends. A log that could make the arm jump is refused
before anything moves (:func:`load_recording`).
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
from wbc.timing.pacing import RateKeeper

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
        self.count = 0

    def add(self, t: float, phase: int, state: ArmState, q, dq, ddq, tau) -> None:
        if self.count == len(self.table):
            self.table = np.vstack([self.table, np.empty_like(self.table)])
        row = self.table[self.count]
        row[0], row[1] = t, phase
        np.concatenate((state.q, state.dq, q, dq, ddq, tau), out=row[2:])
        self.count += 1

    def signals(self) -> dict[str, np.ndarray]:
        out, start = {}, 0
        for name, width in self.widths:
            out[name] = self.table[: self.count, start : start + width].copy()
            start += width
        return out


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
    dt = backend.dt
    limits = robot.limits
    torque_layer = TorqueController(robot, torque, dt=dt)
    command = ArmCommand(tau=np.zeros(robot.nq), q=np.full(robot.nq, np.nan), dq=np.full(robot.nq, np.nan))
    trace = _Trace(robot.nq, int((recording.t[-1] + hold_s + 10.0) / dt) + 1)
    pacer = RateKeeper(dt) if paced else None
    clock = [0.0]
    announced = [-1]

    def cycle(phase: int, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> ArmState:
        if on_phase is not None and announced[0] != phase:
            announced[0] = phase
            on_phase(phase)
        state = backend.read()
        if position_command:
            command.tau[:] = torque_layer.feedforward_effort(state.q, dq, ddq)
            command.q[:] = q
            command.dq[:] = dq
        else:
            command.tau[:] = torque_layer.compute(state.q, state.dq, q, dq, ddq)
        backend.write(command)
        trace.add(clock[0], phase, state, q, dq, ddq, command.tau)
        if advance is not None:
            advance()
        if pacer is not None:
            pacer.wait()
        clock[0] += dt
        return state

    stopped_by_request = False
    ease_s = None
    played = 0
    try:
        state = backend.read()
        ease = ReferenceSmoother(dt, limits.scaled(ease_scale, ease_scale, ease_scale))
        ease.reset(state.q, state.dq)
        reference = ease.reference
        first_velocity = np.clip(recording.dq[0], -ease.limits.velocity, ease.limits.velocity)
        # Ease-in: until the reference arrives at the first pose (ruckig reports Finished).
        while not stop_requested():
            reference = ease.update(recording.q[0], first_velocity)
            cycle(EASE_IN, reference.q, reference.dq, reference.ddq)
            if reference.result == ruckig.Result.Finished:
                ease_s = clock[0]
                break
        # Playback at the recording's own timing.
        brake_from = (reference.q.copy(), reference.dq.copy(), reference.ddq.copy())
        if ease_s is not None:
            start = clock[0]
            k, n = 0, len(recording.t)
            while not stop_requested():
                tau = clock[0] - start
                while k + 1 < n and recording.t[k + 1] <= tau + 1e-12:
                    k += 1
                if tau > recording.t[-1] + 1e-12:
                    break
                cycle(PLAYBACK, recording.q[k], recording.dq[k], recording.ddq[k])
                brake_from = (recording.q[k], recording.dq[k], recording.ddq[k])
                played += 1
        stopped_by_request = stop_requested()
        # Braked stop at the arm's own limits, from the reference state of the last cycle.
        brake = ReferenceSmoother(dt, limits)
        brake.reset(*brake_from)
        brake_start = clock[0]
        while True:
            reference = brake.stop()
            cycle(BRAKE, reference.q, reference.dq, reference.ddq)
            if reference.result == ruckig.Result.Finished or not reference.ok:
                break
        brake_s = clock[0] - brake_start
        rest = reference.q.copy()
        zero = np.zeros(robot.nq)
        for _ in range(int(round(hold_s / dt))):
            cycle(HOLD, rest, zero, zero)
    finally:
        backend.close()
    signals = trace.signals()
    playing = signals["phase"][:, 0] == PLAYBACK
    error = np.abs(signals["q"] - signals["q_ref"])[playing]
    metrics = {
        "cycles": trace.count,
        "ease_in_s": ease_s,
        "played_cycles": played,
        "recording_cycles": len(recording.t),
        "stopped_by_signal": stopped_by_request,
        "brake_s": brake_s,
        "max_playback_joint_error_rad": float(error.max()) if error.size else None,
        "deadline_misses": pacer.misses if pacer is not None else 0,
        "torque_saturated_cycles": torque_layer.counters.saturated,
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
