"""The two halves of a session in separate processes (or on separate machines, as in the study).

``teleop master`` runs :func:`run_master` (a Touch or the simulated Touch, sending to the slave);
``teleop slave`` runs :func:`run_slave` (the controller and the MuJoCo or HEBI arm). Each is paced at
the control rate and stops cleanly on SIGINT/SIGTERM; the slave then writes ``metrics.json`` with the
packet counters into its output folder.
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from robots.interfaces import Backend, MasterDevice
from robots.model import load_robot
from sim.scenario import Scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld, Table, scene_spec
from wbc.control.controller import TeleopController
from wbc.link.udp import AgeCheck, UdpLink
from wbc.runtime.live import LiveOptions, open_live
from wbc.runtime.master_station import MasterStation
from wbc.runtime.pacing import RateKeeper
from wbc.runtime.session import SlaveStation, controller_settings, table_obstacle


class _Stop:
    """Set by SIGINT/SIGTERM; the loops poll it once per cycle."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: object) -> None:
        self.requested = True


@contextmanager
def _stop_on_signals() -> Iterator[_Stop]:
    stop = _Stop()
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run_paced(tick, dt: float, duration: float | None, stop: _Stop) -> int:
    """Call ``tick(now)`` every ``dt`` until ``duration`` has elapsed or a stop is requested; returns
    the number of deadline misses."""
    pacer = RateKeeper(dt)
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
) -> dict:
    """Stream the master to ``peer`` until the duration ends or a signal arrives; returns counters."""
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
    with _stop_on_signals() as stop:
        try:
            misses = _run_paced(station.tick, settings.dt, duration, stop)
        finally:
            touch.close()
            link.close()
    return {"deadline_misses": misses, "link": link.counters.as_dict()}


def run_slave(
    scenario: Scenario,
    listen: tuple[str, int],
    backend: str = "mujoco",
    key: bytes | None = None,
    out_dir: Path | None = None,
    duration: float | None = None,
    remote: bool = False,
    live: LiveOptions | None = None,
) -> dict:
    """Serve the master on ``listen`` until the duration ends or a signal arrives; writes metrics.json.
    ``live`` streams the arm to the browser meanwhile (:mod:`wbc.runtime.live`)."""
    robot = load_robot()
    settings = controller_settings(scenario)
    table = Table()
    arm: Backend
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
    cycle_us: list[float] = []
    stream = None
    if live is not None:
        model = world.model if backend == "mujoco" else scene_spec(scenario.obstacles, table=table).compile()
        try:
            stream = open_live(live, station, model, None, lambda: math.nan, cycles=None)
        except BaseException:
            arm.close()
            link.close()
            raise

    def tick(now: float) -> None:
        station.tick(now)
        cycle_us.append(float(controller.output.compute_us[0]))
        if stream is not None:
            stream.tick(now - start)

    station.start()
    start = time.monotonic()
    with _stop_on_signals() as stop:
        try:
            misses = _run_paced(tick, settings.dt, duration, stop)
        finally:
            arm.close()
            link.close()
            if stream is not None:
                stream.close()
    cycles = np.array(cycle_us) if cycle_us else np.zeros(1)
    counters = link.counters
    metrics = {
        "backend": backend,
        "duration_s": time.monotonic() - start,
        "cycles": len(cycle_us),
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
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
