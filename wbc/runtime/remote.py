"""The two halves of a session in separate processes (or on separate machines, as in the study).

``teleop master`` runs :func:`run_master` (a Touch or the simulated Touch, sending to the slave);
``teleop slave`` runs :func:`run_slave` (the controller and the MuJoCo or HEBI arm). The link is UDP
(``wbc.link.udp``) or Zenoh (``wbc.link.zenoh_link``), with the same sessions either way. Each loop
is paced at the control rate and stops cleanly on SIGINT/SIGTERM; the slave then writes
``metrics.json`` with the packet counters and ``log.mcap`` into its output folder (and appends to a
LeRobot dataset if asked).

Nothing grows with the run: the slave records every cycle into the bounded ring of a
:class:`~wbc.record.recorder.Recorder` that streams to disk in the slack of each period, and its
statistics are computed from that recording after the loop; the master keeps only counters.

- The master says so in one line and fails (:class:`SessionError`) when no slave has answered, or the
  slave has stopped answering, for ``feedback_timeout`` seconds of the master's own running
  (:class:`SlaveSilence`: a master that was itself stopped or descheduled, or on a machine that froze,
  does not blame the slave for the time it could not listen); the operator's keys (when stdin is a
  terminal) change the slave's force scale and feedback on/off (wbc.runtime.operator_keys).
- The slave says in one line which HELLOs it refused and why (wbc.runtime.refusals): the master it
  refuses hears nothing.
- The slave, on the real arm, parks it before releasing the modules (wbc.runtime.park) whatever ends
  the loop: the duration, a signal, an exception (then a SessionError naming it). While the master
  is lost the controller's HOLD keeps the arm braked and commanded.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots.interfaces import MasterDevice
from robots.model import load_robot
from sim.scenario import Scenario
from sim.touch_sim import SimulatedTouch
from wbc.link.packets import Status
from wbc.link.transports import LinkOptions, open_link
from wbc.record.metrics import link_statistics
from wbc.record.outputs import RECORDING, append_to_dataset, prepare_outputs, write_outputs
from wbc.record.recorder import Recorder
from wbc.runtime.arm_config import ArmConfig, load_arm_config
from wbc.runtime.errors import SessionError
from wbc.runtime.live_view import LiveOptions
from wbc.runtime.master_station import MasterStation
from wbc.runtime.operator_keys import HELP, apply_key, terminal_keys
from wbc.runtime.refusals import HelloRefusals
from wbc.runtime.slave_station import build_slave, controller_settings
from wbc.timing.loop import Schedule, run_loop
from wbc.timing.stop import stop_on_signals

if TYPE_CHECKING:
    from wbc.record.dataset import DatasetRequest

#: Default seconds without feedback after which a master gives up.
FEEDBACK_TIMEOUT_S = 5.0
#: The master reads the operator's keys every this many cycles.
KEY_EVERY = 20
#: The most one master cycle adds to the slave's silence (s): a cycle that begins later than this after
#: the one before it finds the master back from a stall of its own, not evidence that the slave is gone.
STALL_CAP_S = 0.5


class SlaveSilence:
    """How long the slave has been silent, on the master's own running time (s).

    Each master cycle without new feedback adds the time since the cycle before it, but at most
    ``cap``: while the master itself does not run (stopped, descheduled, a frozen virtual machine) it
    cannot hear the slave, and what it finds queued on its return is too old to be accepted, so on the
    wall clock the first cycle after a stall of ``feedback_timeout`` would declare a live slave lost.
    New feedback resets it. A slave that is really gone is still declared lost after
    ``feedback_timeout`` of cycles (later only if the master itself keeps stalling)."""

    def __init__(self, start: float, cap: float = STALL_CAP_S) -> None:
        self.cap = cap
        self.seconds = 0.0
        self._last = start
        self._count = 0

    def update(self, now: float, feedback_count: int) -> float:
        """Account for the cycle at ``now`` (``feedback_count``: feedback received so far); the silence."""
        if feedback_count != self._count:
            self._count = feedback_count
            self.seconds = 0.0
        else:
            self.seconds += min(max(now - self._last, 0.0), self.cap)
        self._last = now
        return self.seconds


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_master(
    scenario: Scenario,
    peer: tuple[str, int] | None,
    device: str = "sim",
    key: bytes | None = None,
    library: str | None = None,
    duration: float | None = None,
    remote: bool = False,
    link: LinkOptions | None = None,
    feedback_timeout: float = FEEDBACK_TIMEOUT_S,
    out_dir: Path | None = None,
) -> dict:
    """Stream the master to the slave until the duration ends or a signal arrives; returns counters.
    With ``out_dir``, records every cycle as the slave does (:func:`record_master`) and writes
    ``metrics.json`` (the counters) and ``log.mcap`` there.

    Raises SessionError when the slave has not answered for ``feedback_timeout`` seconds of the master's
    running (:class:`SlaveSilence`)."""
    settings = controller_settings(scenario)
    options = link if link is not None else LinkOptions("udp", peer, remote=remote)
    end = open_link(options, True, key)
    touch: MasterDevice
    try:
        if device == "sim":
            touch = SimulatedTouch(scenario.master.waypoints)
            advance = touch.step
            duration = scenario.duration if duration is None else duration
        elif device == "touch":
            from robots.devices.openhaptics import TouchDevice

            touch = TouchDevice(library_path=library)
            advance = None
        else:
            raise ValueError(f"unknown master device {device!r}; use 'touch' or 'sim'")
    except BaseException:
        end.close()
        raise
    station = MasterStation.from_settings(touch, end, settings, advance=advance)
    target = _describe(options)
    failure: str | None = None
    start = time.monotonic()
    cycle = [0]
    recorder = Recorder(out_dir / RECORDING) if out_dir is not None else None
    step, idle = (station.tick, None) if recorder is None else record_master(station, recorder)

    with stop_on_signals() as stop, terminal_keys() as keys:
        if keys is not None:
            _say(f"teleop: {HELP}")

        sessions = [0]
        silence = SlaveSilence(start)

        def tick(now: float) -> bool:
            nonlocal failure
            step(now)
            cycle[0] += 1
            if end.counters.sessions != sessions[0]:
                sessions[0] = end.counters.sessions
                again = " again (the clutch waits for a fresh press)" if sessions[0] > 1 else ""
                _say(f"teleop: session with the slave at {target} open{again}")
            if keys is not None and cycle[0] % KEY_EVERY == 0:
                _operator_keys(station, keys.read(), now)
            if silence.update(now, station.feedback_count) > feedback_timeout:
                if station.feedback_count:
                    failure = (
                        f"the slave at {target} stopped answering: no feedback for {feedback_timeout:.1f} s"
                    )
                else:
                    failure = (
                        f"no answer from a slave at {target} for {feedback_timeout:.1f} s "
                        "(is `teleop slave` running there, with the same key and link?)"
                    )
                return True
            return False

        try:
            misses = run_loop(
                lambda k, now: tick(now),
                settings.dt,
                Schedule.RESTART,
                duration=duration,
                stop=stop,
                idle=idle,
            ).misses
        finally:
            touch.close()
            end.close()
            if recorder is not None:
                recorder.close()
    result = {
        "deadline_misses": misses,
        "clutch_withheld": station.clutch_withheld,
        "force_requests_acknowledged": station.force_request.acknowledged,
        "force_requests_given_up": station.force_request.given_up,
        "link": end.counters.as_dict(),
    }
    if recorder is not None:
        result["cycles"] = recorder.count
        write_outputs(out_dir, recorder.series(), result)
    if failure is not None:
        raise SessionError(failure)
    return result


def record_master(station: MasterStation, recorder: Recorder) -> tuple[Callable[[float], None], Callable]:
    """Bind the master's signals — ``t`` (s since the first cycle), the stylus ``master_pos`` (m) and
    ``buttons``, the force the slave commanded (``master_command``) and the one rendered after the
    passivity layer (``master_force``, N, Touch frame), ``po_energy`` (J) — and return the loop's
    ``tick(now)`` that records each cycle and the ``idle`` that writes the recording's blocks."""
    t, position, buttons = np.zeros(1), np.full(3, np.nan), np.zeros(1)
    recorder.bind("t", t)
    recorder.bind("master_pos", position)
    recorder.bind("buttons", buttons)
    recorder.bind("master_command", station.command)
    recorder.bind("master_force", station.rendered)
    recorder.bind_scalar("po_energy", lambda: station.passivity.energy)
    recorder.allocate()
    start: list[float] = []

    def tick(now: float) -> None:
        if not start:
            start.append(now)
        station.tick(now)
        t[0] = now - start[0]
        sample = station.sample
        if sample is not None:
            position[:] = sample.position
            buttons[0] = sample.buttons
        recorder.record()

    return tick, recorder.flush_block


def _operator_keys(station: MasterStation, typed: str, now: float) -> None:
    """Turn the keys typed into force requests, from the slave's newest reported state."""
    for key in typed:
        if not station.feedback_count:
            _say("teleop: no slave has answered yet; force keys wait for it")
            return
        feedback = station.feedback
        pending = station.force_request
        scale = float(pending.message.force_scale[0]) if pending.pending else float(feedback.force_scale[0])
        on = (
            pending.message.force_feedback
            if pending.pending
            else bool(feedback.status & Status.FORCE_FEEDBACK)
        )
        wanted = apply_key(key, scale, on)
        if wanted is None:
            continue
        pending.request(*wanted, now)
        asked = float(pending.message.force_scale[0])  # within the bound both ends hold
        state = "on" if pending.message.force_feedback else "off"
        bound = " (its largest)" if asked < wanted[0] else ""
        _say(f"teleop: asking the slave for force feedback {state}, scale {asked:.3f}{bound}")


def _peer_name(end) -> str:
    peer = end.session.peer if end.session is not None else None
    return f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)


def _describe(options: LinkOptions) -> str:
    if options.kind == "udp" and options.address is not None:
        return f"{options.address[0]}:{options.address[1]}"
    return "zenoh " + " ".join((*options.connect, *options.listen))


def run_slave(
    scenario: Scenario,
    listen: tuple[str, int] | None,
    backend: str = "mujoco",
    key: bytes | None = None,
    out_dir: Path | None = None,
    duration: float | None = None,
    remote: bool = False,
    link: LinkOptions | None = None,
    dataset: DatasetRequest | None = None,
    live: LiveOptions | None = None,
    arm_config: ArmConfig | None = None,
) -> dict:
    """Serve the master until the duration ends or a signal arrives; writes metrics.json and log.mcap
    into ``out_dir`` and appends the session to ``dataset`` when given; ``live`` streams the arm to the
    browser meanwhile (:mod:`wbc.runtime.live_view`).

    The simulated arm (``backend`` "mujoco") lives in the scenario's world and takes its settings. The
    real arm ("hebi") takes its modules, cell, workspace and settings from ``arm_config`` (None: the
    packaged config), never from the simulation's scenario; it is parked before its modules are
    released, however the loop ends, and an exception in the loop is then raised as a SessionError.
    Either is :func:`~wbc.runtime.slave_station.build_slave`'s."""
    robot = load_robot(scenario.robot.model) if backend == "mujoco" else load_robot()
    prepare_outputs(dataset, robot=robot)
    if backend == "mujoco":
        cell: Scenario | ArmConfig = scenario
    elif backend == "hebi":
        cell = arm_config if arm_config is not None else load_arm_config()
    else:
        raise ValueError(f"unknown backend {backend!r}; use 'mujoco' or 'hebi'")
    options = link if link is not None else LinkOptions("udp", listen, remote=remote)
    elapsed = np.zeros(1)
    slave = build_slave(
        cell, lambda: open_link(options, False, key), elapsed, robot=robot, out_dir=out_dir, live=live
    )
    end = slave.station.link
    controller = slave.controller
    refusals = HelloRefusals(end, _say)
    travel = [0.0]
    last_tool = np.array(controller.output.tool_position)
    sessions = [0]

    def before(k: int, now: float) -> None:
        elapsed[0] = now - start

    def after(k: int, now: float) -> None:
        if end.counters.sessions != sessions[0]:
            sessions[0] = end.counters.sessions
            force = controller.force
            _say(
                f"teleop: session {sessions[0]} open, with the master at {_peer_name(end)} (force scale "
                f"{force.force_scale_goal:.3f}, feedback {'on' if force.enabled else 'off'})"
            )
        refusals.check(now)
        tool = controller.output.tool_position
        travel[0] += math.dist(tool, last_tool)
        last_tool[:] = tool

    slave.station.start()
    last_tool[:] = controller.output.tool_position
    start = time.monotonic()
    with stop_on_signals() as stop:
        try:
            with slave:  # a real arm is parked before it is released, whatever ends the loop
                misses = slave.run(
                    duration=duration, stop=stop, start=start, before=before, after=after
                ).misses
        except Exception as error:  # noqa: BLE001 — parked by now, reported as one line
            raise SessionError(f"the slave's control loop failed: {type(error).__name__}: {error}") from error
    wall = time.monotonic() - start
    signals = slave.signals()
    cycles = signals["cycle_us"][:, 0] if len(signals["t"]) else np.zeros(1)
    counters = end.counters
    force = controller.force
    metrics = {
        "backend": backend,
        "link": options.kind,
        "duration_s": wall,
        "cycles": slave.recorder.count,
        "cycle_median_us": float(np.median(cycles)),
        "cycle_p99_us": float(np.percentile(cycles, 99)),
        **link_statistics(signals["link_us"][:, 0]),
        "deadline_misses": misses,
        "packets_received": counters.received,
        "packets_accepted": counters.accepted,
        "packets_rejected": counters.rejected_total,
        "packets_lost": counters.lost,
        "handshake_packets": counters.handshake_packets,
        "sessions": counters.sessions,
        "sessions_unconfirmed": counters.unconfirmed,
        "hellos_refused": counters.hellos_refused,
        "rejected_by_reason": {reason.value: n for reason, n in counters.rejected.items() if n},
        "watchdog_trips": controller.counters.watchdog_trips,
        "workspace_clamped": controller.counters.workspace_clamped,
        "engagements": controller.retargeter.counters.engagements,
        "tool_travel_mm": 1e3 * travel[0],
        "force_scale": force.force_scale_goal,
        "force_feedback": force.enabled,
        "force_controls": counters.controls,
        "recorder_forced_flushes": slave.recorder.forced_flushes,
    }
    if out_dir is not None:
        write_outputs(out_dir, signals, metrics, slave.about())
    if dataset is not None:
        log = out_dir / "log.mcap" if out_dir is not None else None
        objects = scenario.objects if slave.world is not None else ()
        metrics["dataset"] = str(append_to_dataset(dataset, signals, slave.arm.cell, log, robot, objects))
    return metrics
