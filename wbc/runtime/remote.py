"""The two halves of a session in separate processes (or on separate machines, as in the study).

``teleop master`` runs :func:`run_master` (a Touch or the simulated Touch, sending to the slave);
``teleop slave`` runs :func:`run_slave` (the controller and the MuJoCo or HEBI arm). Each is paced at
the control rate and stops cleanly on SIGINT/SIGTERM; the slave then writes ``metrics.json`` with the
packet counters and ``log.mcap`` into its output folder (and appends to a LeRobot dataset if asked).

Nothing grows with the run: the slave records every cycle into the bounded ring of a
:class:`~wbc.record.recorder.Recorder` that streams to disk in the slack of each period, and its
statistics are computed from that recording after the loop; the master keeps only counters.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots.interfaces import Backend, MasterDevice
from robots.model import load_robot
from sim.scenario import Scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld, Table
from wbc.control.controller import TeleopController
from wbc.link.udp import AgeCheck, UdpLink
from wbc.record.log import write_log
from wbc.record.recorder import Recorder, layout_path
from wbc.runtime.master_station import MasterStation
from wbc.runtime.pacing import RateKeeper
from wbc.runtime.session import (
    RECORDING,
    SlaveStation,
    append_to_dataset,
    bind_signals,
    controller_settings,
    table_obstacle,
)
from wbc.runtime.stop import StopRequest, stop_on_signals

if TYPE_CHECKING:
    from wbc.record.dataset import DatasetRequest


def _run_paced(
    tick,
    dt: float,
    duration: float | None,
    stop: StopRequest,
    after_work: Callable[[float], object] | None = None,
    idle: Callable[[], object] | None = None,
) -> int:
    """Call ``tick(now)`` every ``dt`` until ``duration`` has elapsed or a stop is requested; returns
    the number of deadline misses (``after_work`` and ``idle`` as in :class:`RateKeeper`)."""
    pacer = RateKeeper(dt, after_work=after_work, idle=idle)
    end = math.inf if duration is None else time.monotonic() + duration
    while not stop.requested and (now := time.monotonic()) < end:
        tick(now)
        pacer.wait()
    return pacer.misses


def run_master(
    scenario: Scenario,
    peer: tuple[str, int],
    device: str = "sim",
    key: bytes | None = None,
    library: str | None = None,
    duration: float | None = None,
    remote: bool = False,
    out_dir: Path | None = None,
) -> dict:
    """Stream the master to ``peer`` until the duration ends or a signal arrives; returns counters.
    With ``out_dir``, records every cycle as the slave does (:func:`record_master`) and writes
    ``metrics.json`` (the counters) and ``log.mcap`` there."""
    settings = controller_settings(scenario)
    age = AgeCheck.ECHO if remote else AgeCheck.SAME_HOST
    link = UdpLink.master_end(peer, key=key, age_check=age)
    touch: MasterDevice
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
    station = MasterStation(touch, link, settings.dt, settings.passivity, advance=advance)
    recorder = Recorder(out_dir / RECORDING) if out_dir is not None else None
    tick, idle = (station.tick, None) if recorder is None else record_master(station, recorder)
    with stop_on_signals() as stop:
        try:
            misses = _run_paced(tick, settings.dt, duration, stop, idle=idle)
        finally:
            touch.close()
            link.close()
            if recorder is not None:
                recorder.close()
    result = {"deadline_misses": misses, "link": link.counters.as_dict()}
    if recorder is not None:
        result["cycles"] = recorder.count
        (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
        write_log(out_dir / "log.mcap", recorder.series(), result)
        (out_dir / RECORDING).unlink(missing_ok=True)
        layout_path(out_dir / RECORDING).unlink(missing_ok=True)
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


def run_slave(
    scenario: Scenario,
    listen: tuple[str, int],
    backend: str = "mujoco",
    key: bytes | None = None,
    out_dir: Path | None = None,
    duration: float | None = None,
    remote: bool = False,
    dataset: DatasetRequest | None = None,
) -> dict:
    """Serve the master on ``listen`` until the duration ends or a signal arrives; writes metrics.json
    and log.mcap into ``out_dir`` and appends the session to ``dataset`` when given."""
    robot = load_robot()
    settings = controller_settings(scenario)
    table = Table()
    arm: Backend
    world: MujocoWorld | None = None
    if backend == "mujoco":
        world = MujocoWorld(scenario.obstacles, control_dt=settings.dt, table=table)
        world.reset(np.array(scenario.robot.q0))
        arm, advance, position_command = world, world.step, False
    elif backend == "hebi":
        from robots.devices.hebi import HebiBackend

        arm, advance, position_command = HebiBackend.connect(), None, True
    else:
        raise ValueError(f"unknown backend {backend!r}; use 'mujoco' or 'hebi'")
    obstacles = (*scenario.obstacles, table_obstacle(table))
    controller = TeleopController(robot, settings, obstacles, position_command=position_command)
    age = AgeCheck.ECHO if remote else AgeCheck.SAME_HOST
    link = UdpLink.slave_end(host=listen[0], port=listen[1], key=key, age_check=age)
    station = SlaveStation(controller, arm, link, advance=advance)
    recorder = Recorder(out_dir / RECORDING if out_dir is not None else None)
    elapsed = np.zeros(1)
    loop_us = np.zeros(1)
    bind_signals(recorder, station, None, world, elapsed)
    recorder.bind_late("loop_us", loop_us)
    recorder.allocate()

    def tick(now: float) -> None:
        elapsed[0] = now - start
        station.tick(now)
        if world is not None:
            world.contact_wrench()
        recorder.record()

    def after_work(work_s: float) -> None:
        loop_us[0] = 1e6 * work_s
        recorder.complete()

    station.start()
    start = time.monotonic()
    with stop_on_signals() as stop:
        try:
            misses = _run_paced(tick, settings.dt, duration, stop, after_work, recorder.flush_block)
        finally:
            recorder.close()
            arm.close()
            link.close()
    wall = time.monotonic() - start
    signals = recorder.series()
    cycles = signals["cycle_us"][:, 0] if len(signals["t"]) else np.zeros(1)
    counters = link.counters
    metrics = {
        "backend": backend,
        "duration_s": wall,
        "cycles": recorder.count,
        "cycle_median_us": float(np.median(cycles)),
        "cycle_p99_us": float(np.percentile(cycles, 99)),
        "deadline_misses": misses,
        "packets_received": counters.received,
        "packets_accepted": counters.accepted,
        "packets_rejected": counters.rejected_total,
        "packets_lost": counters.lost,
        "rejected_by_reason": {reason.value: n for reason, n in counters.rejected.items() if n},
        "watchdog_trips": controller.counters.watchdog_trips,
        "engagements": controller.retargeter.counters.engagements,
        "recorder_forced_flushes": recorder.forced_flushes,
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        log_metrics = metrics | {
            "force_scale": settings.force_scale,
            "rotation": settings.rotation_matrix.ravel().tolist(),
            "scenario": scenario.to_dict(),
        }
        write_log(out_dir / "log.mcap", signals, log_metrics)
        (out_dir / RECORDING).unlink(missing_ok=True)  # log.mcap now holds it
        layout_path(out_dir / RECORDING).unlink(missing_ok=True)
    if dataset is not None:
        metrics["dataset"] = str(append_to_dataset(dataset, signals, scenario.obstacles))
    return metrics
