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
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots import a2085
from robots.model import RobotModel, load_robot
from robots.obstacles import Obstacle
from sim.network import ImpairedLink, NetworkConfig
from sim.scenario import Scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld
from wbc.link.udp import UdpLink
from wbc.record.clearance import SelfClearance
from wbc.record.metrics import compute_metrics, link_statistics, loop_statistics
from wbc.record.outputs import append_to_dataset, prepare_outputs, write_outputs
from wbc.runtime.live_view import LiveOptions
from wbc.runtime.master_station import MasterJob, MasterProcess, MasterRecord, MasterStation
from wbc.runtime.slave_station import build_slave, build_twin, controller_settings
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
    prepare_outputs(dataset, video and out_dir is not None)
    robot = robot if robot is not None else load_robot()
    settings = controller_settings(scenario)
    dt = settings.dt

    sim_time = np.zeros(1)
    clock = (lambda: float(sim_time[0])) if fast else time.monotonic
    network = scenario.network
    net = NetworkConfig(delay_ms=network.delay_ms, jitter_ms=network.jitter_ms, loss=network.loss)
    max_age = 0.05 + 1e-3 * (network.delay_ms + 3.0 * network.jitter_ms)
    slave_end = UdpLink.slave_end(clock=clock, max_age=max_age)
    n_cycles = int(round(scenario.duration / dt))
    master: MasterStation | None = None
    master_process: MasterProcess | None = None
    job: MasterJob | None = None
    cycle_start = np.zeros(1)  # paced: each cycle's start, s after cycle 0's
    if fast:
        touch = SimulatedTouch(scenario.master.waypoints)
        master_end = UdpLink.master_end(slave_end.address, clock=clock, max_age=max_age)
        master = MasterStation.from_settings(
            touch, ImpairedLink(master_end, net), settings, advance=touch.step
        )
        extra = {"master_force": master.rendered, "po_energy": lambda: master.passivity.energy}
    else:  # the master process records its own signals (MasterRecord.at)
        cycles = 2 * n_cycles + 1000  # the slave's loop lags the master's clock by its deadline misses
        job = MasterJob(tuple(scenario.master.waypoints), slave_end.address, settings, net, max_age, cycles)
        extra = {"elapsed": cycle_start}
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
        signals=extra,
    )

    bar = _progress(n_cycles, progress)
    steal_before = None  # paced runs: the hypervisor's steal time when the loop starts
    start = clock()
    record: MasterRecord | None = None
    stop = StopRequest().install()

    def before(k: int, now: float) -> None:
        sim_time[0] = k * dt
        if master is not None:
            master.tick(now)
        else:
            cycle_start[0] = now - start

    def after(k: int, now: float) -> None:
        if k % 100 == 99:
            if bar is not None:
                bar.update(100)
            if master_process is not None:
                master_process.check()

    try:
        with slave:
            if job is not None:
                master_process = MasterProcess(job)
                start = clock() + START_DELAY_S
                master_process.start(start)
                while clock() < start - SEED_LEAD_S:
                    pass
                slave.station.start()
                steal_before = steal_seconds()
                loop = slave.run(cycles=n_cycles, stop=stop, start=start, before=before, after=after)
            else:
                slave.station.start()
                loop = slave.run(cycles=n_cycles, stop=stop, before=before, after=after)
            wall = clock() - start  # the loop's, before the master's hand-over and the clearances
            steal = steal_since(steal_before)
            if master_process is not None:
                record = master_process.stop()
            signals = slave.signals()
    finally:
        stop.restore()
        if bar is not None:
            bar.close()
        if master is not None:
            master.device.close()
            master.link.close()
        if master_process is not None:
            master_process.close()

    # After the loop's signal handlers are gone: a second Ctrl-C interrupts what follows.
    world, controller = slave.world, slave.controller
    signals.update(clearances(world, robot, scenario.obstacles, signals["q"]))
    elapsed = signals.pop("elapsed", None)
    if record is not None:
        signals.update(record.at(elapsed[:, 0]))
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
    if record is not None:
        activations, master_late = record.passivity_activations, record.late_cycles
    else:
        activations, master_late = master.passivity.counters.activations, 0
    metrics.update(
        deadline_misses=loop.misses,
        **(loop_statistics(signals["loop_us"][:, 0], dt) if "loop_us" in signals else {}),
        **link_statistics(signals["link_us"][:, 0]),
        master_late_cycles=master_late,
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
        passivity_activations=activations,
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
        run.paths["dataset"] = append_to_dataset(dataset, signals, scenario.obstacles, log)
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
    qpos = [world.model.joint(name).qposadr[0] for name in a2085.JOINT_NAMES]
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
