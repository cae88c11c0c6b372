"""The simulated session: a simulated Touch's master station and the assembled slave, over real
loopback UDP, the MuJoCo twin of the arm; records every signal and writes metrics, plots and the MCAP log.

The slave is :func:`wbc.runtime.slave_station.build_slave`'s, as on the hardware; this module adds the
master's side (:class:`~wbc.runtime.master_station.MasterStation`), the network's impairments, the
clearances and the feel's metrics after the run, and the video.

Paced (the default), the session runs as the hardware would: in real time at the control rate, the
master in a process of its own (:class:`~wbc.runtime.master_station.MasterProcess`, as the Touch's servo
loop is on the hardware), the slave spinning through its periods in this one, every clock
``time.monotonic``; ``loop_us`` and the deadline misses are then the slave's alone. ``fast`` runs
both stations in one unpaced loop on the simulated time (links, watchdog and impairments all read
it), so such a run is reproducible.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots.model import RobotModel, load_robot
from robots.obstacles import Obstacle
from sim.network import ImpairedLink, NetworkConfig
from sim.scenario import Scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld
from wbc.control.settings import ControllerSettings
from wbc.link.udp import UdpLink
from wbc.record.clearance import SelfClearance
from wbc.record.metrics import compute_metrics, link_statistics, loop_statistics
from wbc.record.outputs import append_to_dataset, prepare_outputs, write_outputs
from wbc.runtime.live_view import LiveOptions
from wbc.runtime.master_station import MasterJob, MasterProcess, MasterRecord, MasterStation
from wbc.runtime.slave_station import Signal, build_slave, build_twin, controller_settings
from wbc.timing.steal import steal_seconds, steal_since
from wbc.timing.stop import StopRequest

if TYPE_CHECKING:
    from wbc.record.dataset import DatasetRequest

#: A paced run's cycle 0 starts this long after the master process is told to go (s), so both are ready.
START_DELAY_S = 0.05
#: The slave re-reads the arm and seeds its controller this long before cycle 0 (s), as the last thing
#: before the loop, so the caches have no time to cool before cycle 0 (docs/performance.md).
SEED_LEAD_S = 0.005


@dataclass
class SimRun:
    """What :func:`run_sim` leaves behind."""

    metrics: dict[str, float | int | None]
    signals: dict[str, np.ndarray]
    paths: dict[str, Path] = field(default_factory=dict)


class SimulatedOperator:
    """The master's side of a simulated session: a simulated Touch held by the scenario's scripted
    operator, its :class:`~wbc.runtime.master_station.MasterStation` in the slave's loop (``fast``: one
    unpaced loop on the simulated time) or in a process of its own (paced:
    :class:`~wbc.runtime.master_station.MasterProcess`, as the Touch's servo loop is on the hardware).

    :attr:`signals` join the slave's recording: in the loop, the force the station rendered and its
    passivity energy; paced, each slave cycle's start (``elapsed``, s after cycle 0's), at which
    :meth:`master_signals` samples the process's own record once it is stopped."""

    def __init__(
        self,
        scenario: Scenario,
        settings: ControllerSettings,
        slave: tuple[str, int],
        network: NetworkConfig,
        max_age: float,
        clock: Callable[[], float],
        fast: bool,
        cycles: int,
    ) -> None:
        self.clock = clock
        self.station: MasterStation | None = None
        self.process: MasterProcess | None = None
        self.record: MasterRecord | None = None
        self._job: MasterJob | None = None
        self._cycle_start = np.zeros(1)
        #: When cycle 0 begins (:meth:`launch` sets it for a paced run).
        self.start = clock()
        if fast:
            touch = SimulatedTouch(scenario.master.waypoints)
            end = UdpLink.master_end(slave, clock=clock, max_age=max_age)
            self.station = station = MasterStation.from_settings(
                touch, ImpairedLink(end, network), settings, advance=touch.step
            )
            self.signals: dict[str, Signal] = {
                "master_force": station.rendered,
                "po_energy": lambda: station.passivity.energy,
            }
        else:
            most = 2 * cycles + 1000  # the slave's loop lags the master's clock by its deadline misses
            waypoints = tuple(scenario.master.waypoints)
            self._job = MasterJob(waypoints, slave, settings, network, max_age, most)
            self.signals = {"elapsed": self._cycle_start}

    def launch(self) -> float:
        """Paced: start the master process, give it cycle 0's time, :data:`START_DELAY_S` from now, and
        return at :data:`SEED_LEAD_S` before it. Returns cycle 0's time."""
        if self._job is not None:
            self.process = MasterProcess(self._job)
            self.start = self.clock() + START_DELAY_S
            self.process.start(self.start)
            while self.clock() < self.start - SEED_LEAD_S:
                pass
        return self.start

    def tick(self, now: float) -> None:
        """The master's cycle in the slave's loop, or (paced) the note of when the slave's began."""
        if self.station is not None:
            self.station.tick(now)
        else:
            self._cycle_start[0] = now - self.start

    def check(self) -> None:
        """Raise a master process's failure (cheap: every hundred cycles)."""
        if self.process is not None:
            self.process.check()

    def stop(self) -> None:
        """End a master process and take its record."""
        if self.process is not None:
            self.record = self.process.stop()

    def close(self) -> None:
        if self.station is not None:
            self.station.device.close()
            self.station.link.close()
        if self.process is not None:
            self.process.close()

    def master_signals(self, signals: dict[str, np.ndarray]) -> None:
        """Paced: replace ``elapsed`` in the slave's ``signals`` by the master's, as the slave saw them."""
        elapsed = signals.pop("elapsed", None)
        if self.record is not None:
            signals.update(self.record.at(elapsed[:, 0]))

    @property
    def passivity_activations(self) -> int:
        if self.record is not None:
            return self.record.passivity_activations
        return self.station.passivity.counters.activations

    @property
    def late_cycles(self) -> int:
        """Master cycles begun more than a period late (the process's; 0 in the slave's loop)."""
        return self.record.late_cycles if self.record is not None else 0


def run_sim(
    scenario: Scenario,
    out_dir: Path | None = None,
    fast: bool = False,
    viewer: bool = False,
    video: bool = False,
    progress: bool = True,
    robot: RobotModel | None = None,
    dataset: DatasetRequest | None = None,
    live: LiveOptions | None = None,
) -> SimRun:
    """The simulated session end to end (module docstring); writes outputs when ``out_dir`` is given,
    appends the run to a LeRobot dataset when ``dataset`` is, and streams it to the browser while it
    runs when ``live`` is (:mod:`wbc.runtime.live_view`).

    Every cycle is recorded into the bounded ring of a :class:`~wbc.record.recorder.Recorder` that
    streams to disk (``out_dir/recording.f64``, else a temporary file), so memory does not grow with
    the duration; SIGINT or SIGTERM ends the loop after the current cycle and everything recorded
    until then is evaluated and written, as at the end of the scenario.
    """
    robot = robot if robot is not None else load_robot(scenario.robot.model)
    prepare_outputs(dataset, video and out_dir is not None, robot)
    settings = controller_settings(scenario)
    dt = settings.dt
    sim_time = np.zeros(1)
    clock = (lambda: float(sim_time[0])) if fast else time.monotonic
    network = scenario.network
    net = NetworkConfig(delay_ms=network.delay_ms, jitter_ms=network.jitter_ms, loss=network.loss)
    max_age = 0.05 + 1e-3 * (network.delay_ms + 3.0 * network.jitter_ms)
    n_cycles = int(round(scenario.duration / dt))
    slave_end = UdpLink.slave_end(clock=clock, max_age=max_age)
    operator = SimulatedOperator(scenario, settings, slave_end.address, net, max_age, clock, fast, n_cycles)
    try:
        slave = build_slave(
            scenario,
            ImpairedLink(slave_end, net),
            sim_time,
            robot=robot,
            twin=partial(build_twin, viewer=viewer),
            paced=not fast,
            out_dir=out_dir,
            live=live,  # started before the master process: its start-up is then nobody's deadline
            cycles=n_cycles,
            signals=operator.signals,
        )
    except BaseException:
        operator.close()
        raise
    bar = _progress(n_cycles, progress)

    def before(k: int, now: float) -> None:
        sim_time[0] = k * dt
        operator.tick(now)

    def after(k: int, now: float) -> None:
        if k % 100 == 99:
            if bar is not None:
                bar.update(100)
            operator.check()

    stop = StopRequest().install()
    try:
        with slave:
            start = operator.launch()
            slave.station.start()
            steal_before = steal_seconds() if not fast else None  # the hypervisor's, paced
            loop = slave.run(cycles=n_cycles, stop=stop, start=start, before=before, after=after)
            wall = clock() - start  # the loop's, before the master's hand-over and the clearances
            steal = steal_since(steal_before)
            operator.stop()
            signals = slave.signals()
    finally:
        stop.restore()
        if bar is not None:
            bar.close()
        operator.close()

    # After the loop's signal handlers are gone: a second Ctrl-C interrupts what follows.
    world, controller = slave.world, slave.controller
    signals.update(clearances(world, robot, scenario.obstacles, signals["q"]))
    operator.master_signals(signals)
    metrics = compute_metrics(
        signals,
        controller.limits,
        settings.force.scale,
        settings.retarget.rotation_matrix,
        dt,
        controller.force.peak_force,
        link_delay_s=1e-3 * network.delay_ms,
    )
    counters = slave_end.counters
    metrics.update(
        deadline_misses=loop.misses,
        **(loop_statistics(signals["loop_us"][:, 0], dt) if "loop_us" in signals else {}),
        **link_statistics(signals["link_us"][:, 0]),
        master_late_cycles=operator.late_cycles,
        paced=not fast,
        wall_time_s=wall if not fast else None,
        steal_s=steal,
        packets_received=counters.received,
        packets_rejected=counters.rejected_total,
        packets_lost=counters.lost,
        watchdog_trips=controller.counters.watchdog_trips,
        workspace_clamped=controller.counters.workspace_clamped,
        ik_fallbacks=controller.counters.ik_fallbacks,
        smoother_errors=controller.counters.reference_errors,
        retarget_rejections=controller.retargeter.counters.rejected,
        passivity_activations=operator.passivity_activations,
        min_passivity_energy_j=float(np.min(signals["po_energy"])) if len(signals["t"]) else 0.0,
        recorder_forced_flushes=slave.recorder.forced_flushes,
        stopped_by_signal=stop.signal is not None,
    )
    if slave.stream is not None:  # what reached the viewer: frames logged, frames the live process lost
        report = slave.live_report
        metrics.update(live_frames=slave.stream.frames, live_dropped=report.dropped if report else None)
    run = SimRun(metrics, signals)
    if out_dir is not None:
        run.paths = write_outputs(out_dir, signals, metrics, slave.about(), plot_period=dt)
        if video:
            run.paths["video"] = render_video(world, signals, out_dir)
    if dataset is not None:
        log = run.paths.get("log")
        run.paths["dataset"] = append_to_dataset(
            dataset, signals, scenario.obstacles, log, robot, scenario.objects
        )
    return run


def clearances(
    world: MujocoWorld, robot: RobotModel, obstacles: tuple[Obstacle, ...], q_log: np.ndarray
) -> dict[str, np.ndarray]:
    """At every recorded configuration, after the run (metrics, not control: the loop does not pay for
    them): the arm's closest approach to the keep-out obstacles (MuJoCo's ``mj_geomDistance``; NaN
    with none) and to itself (coal, every pair two or more joints apart), in m, as (cycles, 1)."""
    keep_out = [k for k, obstacle in enumerate(obstacles) if not obstacle.contact]
    own = SelfClearance(robot)
    to_obstacles = np.full((len(q_log), 1), np.nan)
    to_self = np.empty((len(q_log), 1))
    for i, q in enumerate(q_log):
        to_self[i, 0] = own.update(q)
        if keep_out:
            world.place(q)
            to_obstacles[i, 0] = min(world.distance(k) for k in keep_out)
    return {"obstacle_distance": to_obstacles, "self_distance": to_self}


def render_video(
    world: MujocoWorld, signals: dict[str, np.ndarray], out_dir: Path, fps: float = 30.0
) -> Path:
    """Re-render the recorded joint trajectory offscreen (after the run, so it costs the loop nothing):
    only the recorded cycles that begin a frame are placed and rendered."""
    import mujoco

    from sim.render import FrameRecorder
    from wbc.record.dataset import episode_rows

    recorder = FrameRecorder(world.model, out_dir / "frames", name="teleop", fps=fps)
    data = world.data
    qpos = [world.model.joint(name).qposadr[0] for name in world.robot.arm.joint_names]
    t_all = np.asarray(signals["t"][:, 0])
    rows = episode_rows(t_all, np.ones(len(t_all), bool), int(round(fps)), "run")
    for j, row in enumerate(rows[0] if rows else ()):
        data.time = t_all[0] + j / fps  # the frame's time (its cycle begins within a period of it)
        data.qpos[qpos] = signals["q"][row]
        mujoco.mj_forward(world.model, data)
        recorder.capture(data)
    paths = recorder.close()
    return paths[0] if len(paths) == 1 else out_dir / "frames"


def _progress(total: int, enabled: bool):
    if not enabled or total < 3000:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="cycle",
        unit_scale=True,
        file=sys.stderr,
        mininterval=0.5,
        desc="teleop",
        leave=False,
    )
