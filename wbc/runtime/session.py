"""The teleoperation session: the master station, the slave station, and the loop that owns the clock.

- :class:`SlaveStation` — link → :class:`~wbc.control.controller.TeleopController` → backend; force → link.
- :func:`run_sim` — the simulated Touch's :class:`~wbc.runtime.master_station.MasterStation` and the slave
  station over real loopback UDP, the MuJoCo arm; records every signal and writes metrics, plots and
  the MCAP log.

Paced (the default), the session runs as the hardware would: in real time at the control rate, the
master in a process of its own (:class:`~wbc.runtime.master_station.MasterProcess`, as the Touch's servo
loop is on the hardware), the slave spinning through its periods in this one, every clock
``time.monotonic``; ``loop_us`` and the deadline misses are then the slave's alone. ``fast`` runs
both stations in one unpaced loop on the simulated time (links, watchdog and impairments all read
it), so such a run is reproducible.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots.interfaces import Backend
from robots.model import DEFAULT_ROBOT, RobotModel, arm_facts, load_robot
from robots.numerics.finite import all_finite
from robots.obstacles import Obstacle, as_modelled
from sim.network import ImpairedLink, NetworkConfig
from sim.objects import SceneObject
from sim.scenario import Scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld, Table
from wbc.control.controller import Mode, TeleopController
from wbc.control.settings import ControllerSettings
from wbc.link.packets import SlaveFeedback, Status
from wbc.link.udp import UdpLink
from wbc.record.clearance import SelfClearance
from wbc.record.log import write_log
from wbc.record.metrics import compute_metrics
from wbc.record.plots import plot_run
from wbc.record.recorder import Recorder, layout_path
from wbc.runtime.force_control import apply_force_control
from wbc.runtime.live import LiveOptions, open_live
from wbc.runtime.master_station import MasterJob, MasterProcess, MasterRecord, MasterStation
from wbc.timing.loop import Schedule, run_loop
from wbc.timing.steal import steal_seconds, steal_since
from wbc.timing.stop import StopRequest

if TYPE_CHECKING:
    from wbc.record.dataset import DatasetRequest

#: A paced run's cycle 0 starts this long after the master process is told to go (s), so both are ready.
START_DELAY_S = 0.05
#: The slave re-reads the arm and seeds its controller this long before cycle 0 (s), as the last thing
#: before the loop, so the caches have no time to cool before cycle 0 (docs/performance.md).
SEED_LEAD_S = 0.005
#: The stream of recorded cycles in the output folder while a run lasts (log.mcap replaces it).
RECORDING = "recording.f64"
# The status bits as plain ints: combining IntFlag members costs microseconds per cycle.
_ENGAGED, _WATCHDOG_TRIPPED, _FORCE_FEEDBACK = (
    int(Status.ENGAGED),
    int(Status.WATCHDOG_TRIPPED),
    int(Status.FORCE_FEEDBACK),
)


class SlaveStation:
    """The slave's side of one cycle: newest master sample → controller → backend; force → master.

    The operator's force controls (CONTROL messages: scale, feedback on/off) hold for the session that
    sent them: when the link opens a new session the force renderer heads back to the configured scale
    and feedback state (ramped, as any change), so one operator's setting never carries into the next
    operator's session."""

    def __init__(
        self,
        controller: TeleopController,
        backend: Backend,
        link: UdpLink | ImpairedLink,
        advance: Callable[[], object] | None = None,
    ) -> None:
        """``advance()`` steps a simulated backend's physics by one period (None for real hardware)."""
        self.controller = controller
        self.backend = backend
        self.link = link
        self.advance = advance
        self.feedback = SlaveFeedback()
        self.send_errors = 0
        #: Time the link's receive took this cycle (µs): the flood-bounded slice of the loop.
        self.link_us = np.zeros(1)
        self._sessions = link.counters.sessions
        self.start()

    def start(self) -> None:
        """Read the arm and seed the controller from it (``controller.reset``, which also primes its
        solvers). The constructor does it; do it again right before cycle 0 when time has passed since:
        a real arm may have moved, and set-up work (the recorder's tens of MB) has left the caches cold."""
        self.state = self.backend.read()
        self.controller.reset(self.state)

    def tick(self, now: float) -> None:
        received = time.perf_counter_ns()
        sample = self.link.poll()
        control = self.link.take_control()
        self.link_us[0] = (time.perf_counter_ns() - received) * 1e-3
        if self.link.counters.sessions != self._sessions:
            self._sessions = self.link.counters.sessions
            self._new_session()
        if control is not None:
            apply_force_control(self.controller.force, control)
        self.state = self.backend.read()
        out = self.controller.step(sample, self.state, now)
        self.backend.write(out.command)
        fb = self.feedback
        fb.force[:] = out.master_force
        if all_finite(self.state.q):  # the feedback carries six joints (the master shows none of them)
            n = min(len(fb.q), len(self.state.q))
            fb.q[:n] = self.state.q[:n]
        fb.ee_position[:] = out.tool_position
        fb.force_scale[0] = self.controller.force.force_scale_goal
        fb.surface_normal[:] = out.surface_normal
        fb.surface_offset[:] = out.surface_offset
        fb.status = (
            (_ENGAGED if out.engaged else 0)
            | (_WATCHDOG_TRIPPED if self.controller.mode is Mode.HOLD else 0)
            | (_FORCE_FEEDBACK if self.controller.force.enabled else 0)
        )
        try:
            self.link.send(fb)
        except ValueError:
            self.send_errors += 1
        if self.advance is not None:
            self.advance()

    def _new_session(self) -> None:
        """A new session starts at the configured force scale and feedback state (class docstring)."""
        configured = self.controller.settings.force
        self.controller.force.set_force_scale(configured.scale)
        self.controller.force.set_force_feedback(configured.feedback)


def table_obstacle(table: Table) -> Obstacle:
    """The table top as a keep-out slab for the IK (the arm's base stands on it)."""
    return Obstacle(
        "table",
        "box",
        np.array([table.center_x, table.center_y, -0.01]),
        np.array([table.size_x, table.size_y, 0.02]),
        mount=True,
    )


def build_twin(
    scenario: Scenario, dt: float, table: Table | None = None, viewer: bool = False
) -> MujocoWorld:
    """The scenario's MuJoCo twin: its world, the kit its ``robot`` block describes (the real kit by
    default), the arm at rest at ``robot.q0`` — refused if that puts it inside an obstacle."""
    world = MujocoWorld(
        scenario.obstacles,
        control_dt=dt,
        table=table or Table(),
        kit=scenario.robot.kit(),
        viewer=viewer,
        robot=load_robot(scenario.robot.model),
        objects=scenario.objects,
    )
    world.reset(np.array(scenario.robot.q0))
    world.check_start()
    return world


def twin_controller(
    scenario: Scenario, settings: ControllerSettings, robot: RobotModel, table: Table
) -> TeleopController:
    """The controller of the scenario's twin, told what a user could tell it: the obstacles declared
    known, where they are believed to be (:func:`robots.obstacles.as_modelled`), the table, and the
    payload if it is declared."""
    arm = robot.carrying(scenario.robot.declared_payload)
    return TeleopController(arm, settings, (*as_modelled(scenario.obstacles), table_obstacle(table)))


def controller_settings(scenario: Scenario) -> ControllerSettings:
    """The defaults, with the arm's own settings (its data file's ``controller`` block: the torque gains
    that suit it), then the scenario's ``retarget`` shorthands and its ``controller`` block applied;
    ConfigurationError naming the field (a quantity set in both of the scenario's is an error, and so
    is a per-joint setting that is not one per joint of the arm)."""
    arm = arm_facts(scenario.robot.model)
    defaults = ControllerSettings().with_overrides(arm.controller)
    settings = defaults.with_overrides(scenario.controller, retarget=scenario.retarget.given())
    settings.torque.check(arm.dof)
    return settings


@dataclass
class SimRun:
    """What :func:`run_sim` leaves behind."""

    metrics: dict[str, float | int | None]
    signals: dict[str, np.ndarray]
    paths: dict[str, Path] = field(default_factory=dict)


def bind_signals(
    recorder: Recorder,
    slave: SlaveStation,
    master: MasterStation | None,
    world: MujocoWorld | None,
    t: np.ndarray,
) -> None:
    """Bind the session's signals (:mod:`wbc.record.metrics` names them): the slave station's, the
    true contact force when the arm is simulated (``world``), the master's when it runs here."""
    out = slave.controller.output
    reference = slave.controller.joint_reference.reference
    state = slave.backend.read()  # the backend refills this same object every cycle
    recorder.bind("t", t)
    recorder.bind("q", state.q)
    recorder.bind("dq", state.dq)
    recorder.bind("q_ik", slave.controller.reference.q)
    recorder.bind("q_ref", reference.q)
    recorder.bind("dq_ref", reference.dq)
    recorder.bind("ddq_ref", reference.ddq)
    recorder.bind("ddq_limit", out.acceleration_limit)
    recorder.bind("tau", out.command.tau)
    recorder.bind("target_pos", out.target_position)
    recorder.bind("target_rot", out.target_rotation)
    recorder.bind("ik_target_pos", out.ik_target_position)
    recorder.bind("press_force", out.press_force)
    recorder.bind("ee_pos", out.tool_position)
    recorder.bind("ee_rot", out.tool_rotation)
    recorder.bind("engaged", out.flags[0:1])
    recorder.bind("hold", out.flags[1:2])
    recorder.bind("ik_ok", out.flags[2:3])
    recorder.bind("governed", out.flags[4:5])
    recorder.bind("touching", out.flags[5:6])
    recorder.bind("wrench", out.wrench)
    recorder.bind("wrench_est", out.wrench_estimate)
    recorder.bind("payload_est", out.payload_estimate)
    recorder.bind("operator_force", out.operator_force)
    recorder.bind("master_pos", out.master_position)
    recorder.bind("master_rot", out.master_rotation)
    recorder.bind("surface_normal", out.surface_normal)
    recorder.bind("surface_offset", out.surface_offset)
    if world is not None:
        recorder.bind("contact_force", world.contact_wrench()[:3])
        if len(world.objects):
            recorder.bind("objects_pos", world.object_pos)
            recorder.bind("objects_rot", world.object_rot)
    if slave.controller.gripper is not None:
        recorder.bind("gripper", out.gripper)
        recorder.bind("gripper_pos", state.gripper)
    recorder.bind("cycle_us", out.compute_us)
    recorder.bind("stage_us", out.stage_us)
    recorder.bind("master_command", out.master_force)  # what the slave commands the Touch to render
    recorder.bind("link_us", slave.link_us)
    recorder.bind_scalar("force_scale", lambda: slave.controller.force.force_scale)
    recorder.bind_scalar("force_gate", lambda: slave.controller.force.gain)
    if master is not None:  # else the master process records its own (MasterRecord.at)
        recorder.bind("master_force", master.rendered)
        recorder.bind_scalar("po_energy", lambda: master.passivity.energy)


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
    runs when ``live`` is (:mod:`wbc.runtime.live`).

    Every cycle is recorded into the bounded ring of a :class:`~wbc.record.recorder.Recorder` that
    streams to disk (``out_dir/recording.f64``, else a temporary file), so memory does not grow with
    the duration; SIGINT or SIGTERM ends the loop after the current cycle and everything recorded
    until then is evaluated and written, as at the end of the scenario.
    """
    robot = robot if robot is not None else load_robot(scenario.robot.model)
    prepare_outputs(dataset, video and out_dir is not None, robot)
    settings = controller_settings(scenario)
    dt = settings.dt
    table = Table()
    world = build_twin(scenario, dt, table, viewer)
    controller = twin_controller(scenario, settings, robot, table)

    sim_time = np.zeros(1)
    clock = (lambda: float(sim_time[0])) if fast else time.monotonic
    network = scenario.network
    net = NetworkConfig(delay_ms=network.delay_ms, jitter_ms=network.jitter_ms, loss=network.loss)
    max_age = 0.05 + 1e-3 * (network.delay_ms + 3.0 * network.jitter_ms)
    slave_end = UdpLink.slave_end(clock=clock, max_age=max_age)
    slave = SlaveStation(controller, world, ImpairedLink(slave_end, net), advance=world.step)
    n_cycles = int(round(scenario.duration / dt))
    master: MasterStation | None = None
    master_process: MasterProcess | None = None
    job: MasterJob | None = None
    if fast:
        touch = SimulatedTouch(scenario.master.waypoints)
        master_end = UdpLink.master_end(slave_end.address, clock=clock, max_age=max_age)
        master_link = ImpairedLink(master_end, net)
        master = MasterStation(
            touch,
            master_link,
            dt,
            settings.force.passivity,
            advance=touch.step,
            damping=settings.master.damping,
            surface_stiffness=settings.master.surface_stiffness,
            surface_damping=settings.master.surface_damping,
        )
    else:
        cycles = 2 * n_cycles + 1000  # the slave's loop lags the master's clock by its deadline misses
        waypoints = tuple(scenario.master.waypoints)
        job = MasterJob(
            waypoints,
            slave_end.address,
            dt,
            settings.force.passivity,
            net,
            max_age,
            cycles,
            damping=settings.master.damping,
            surface_stiffness=settings.master.surface_stiffness,
            surface_damping=settings.master.surface_damping,
        )

    recorder = Recorder(out_dir / RECORDING if out_dir is not None else None)
    bind_signals(recorder, slave, master, world, sim_time)
    cycle_start = np.zeros(1)  # paced: each cycle's start, s after cycle 0's
    loop_us = np.zeros(1)  # paced: each loop iteration's work, known after its row is recorded
    if not fast:
        recorder.bind("elapsed", cycle_start)
        recorder.bind_late("loop_us", loop_us)
    recorder.allocate()

    def after_work(work_s: float) -> None:
        loop_us[0] = 1e6 * work_s
        recorder.complete()

    bar = _progress(n_cycles, progress)
    stream = None
    steal_before = None  # paced runs: the hypervisor's steal time when the loop starts
    start = clock()
    record: MasterRecord | None = None
    stop = StopRequest().install()

    def step(k: int, now: float) -> None:
        sim_time[0] = k * dt
        if master is not None:
            master.tick(now)
        else:
            cycle_start[0] = now - start
        slave.tick(now)
        world.contact_wrench()
        recorder.record()
        if stream is not None:
            stream.tick(sim_time[0])
        if k % 100 == 99:
            if bar is not None:
                bar.update(100)
            if master_process is not None:
                master_process.check()

    try:
        if live is not None:  # started before the master process: its start-up is then nobody's deadline

            def last_work_us() -> float:  # the previous loop iteration's work (paced runs)
                return float(loop_us[0]) if not fast else math.nan

            stream = open_live(live, slave, world.model, world.contact_wrench()[:3], last_work_us, n_cycles)
        if job is not None:
            master_process = MasterProcess(job)
            start = clock() + START_DELAY_S
            master_process.start(start)
            while clock() < start - SEED_LEAD_S:
                pass
            slave.start()
            steal_before = steal_seconds()
            loop = run_loop(
                step,
                dt,
                Schedule.RESTART,
                cycles=n_cycles,
                stop=stop,
                start=start,
                after_work=after_work,
                idle=recorder.flush_block,
            )
        else:
            slave.start()
            loop = run_loop(step, dt, Schedule.FREE, cycles=n_cycles, stop=stop, idle=recorder.flush_block)
        wall = clock() - start  # the loop's, before the master's hand-over and the clearances
        steal = steal_since(steal_before)
        if master_process is not None:
            record = master_process.stop()
        signals = recorder.series()
    finally:
        stop.restore()
        recorder.close()
        if bar is not None:
            bar.close()
        if master is not None:
            master.device.close()
            master.link.close()
        if master_process is not None:
            master_process.close()
        slave.link.close()
        world.close()
        live_report = stream.close() if stream is not None else None

    # After the loop's signal handlers are gone: a second Ctrl-C interrupts what follows.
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
        recorder_forced_flushes=recorder.forced_flushes,
        stopped_by_signal=stop.signal is not None,
    )
    if stream is not None:  # what reached the viewer: frames logged, frames the live process lost
        metrics.update(live_frames=stream.frames, live_dropped=live_report.dropped if live_report else None)
    run = SimRun(metrics, signals)
    if out_dir is not None:
        run.paths = write_outputs(out_dir, signals, metrics, settings, dt, scenario)
        if video:
            run.paths["video"] = render_video(world, signals, out_dir)
        (out_dir / RECORDING).unlink(missing_ok=True)  # log.mcap now holds it (the views stay mapped)
        layout_path(out_dir / RECORDING).unlink(missing_ok=True)
    if dataset is not None:
        log = run.paths.get("log")
        run.paths["dataset"] = append_to_dataset(
            dataset, signals, scenario.obstacles, log, robot, scenario.objects
        )
    return run


def prepare_outputs(
    dataset: DatasetRequest | None, video: bool = False, robot: RobotModel | None = None
) -> None:
    """Before a session: refuse a dataset it could not be appended to (another rate, or features: another
    arm's, ``robot``'s by default the default arm: DatasetError, one line) and make sure its pictures
    can be rendered here (a dataset's, ``video``'s: OffscreenUnavailable, one line saying what to
    install), so that no session is recorded only to be refused at its end."""
    if dataset is None and not video:
        return
    from sim.render import CAMERAS, check_offscreen

    if dataset is not None:
        for_arm(dataset, robot).check(CAMERAS)
        check_offscreen(dataset.width, dataset.height)
    else:
        check_offscreen()


def for_arm(request: DatasetRequest, robot: RobotModel | None) -> DatasetRequest:
    """``request`` for a recording of ``robot`` (None: the default arm): its features' names."""
    from wbc.record.dataset import Schema

    arm = robot.arm if robot is not None and robot.arm is not None else arm_facts(DEFAULT_ROBOT)
    return dataclasses.replace(request, schema=Schema.of(arm))


def append_to_dataset(
    request: DatasetRequest,
    signals: dict[str, np.ndarray],
    obstacles: tuple[Obstacle, ...],
    log: Path | None = None,
    robot: RobotModel | None = None,
    objects: tuple[SceneObject, ...] = (),
) -> Path:
    """Append a recorded run of ``robot`` (None: the default arm) to a LeRobot dataset, its pictures
    rendered from the recorded joint positions, objects' poses and fingers' opening in the scenario's
    scene (:class:`sim.render.CameraRig`), after the run. If the append fails to write (a full disk)
    the dataset is as it was, and the error names ``log``, the run's MCAP log, from which ``teleop
    export`` can append it later."""
    from sim.render import CameraRig
    from wbc.record.dataset_edit import DatasetWriteError

    request = for_arm(request, robot)
    cameras = CameraRig(obstacles, request.width, request.height, robot=robot, objects=objects)
    try:
        return request.append(signals, cameras)
    except DatasetWriteError as error:
        if log is None or not log.exists():
            raise
        raise DatasetWriteError(
            f"{error}; the run is kept in {log} (teleop export {log} --dataset {request.root} appends it)"
        ) from error
    finally:
        cameras.close()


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


def loop_statistics(work: np.ndarray, period: float) -> dict[str, float | int]:
    """The slave loop iteration's work (the controller, its link end, the physics, the recording; µs):
    median, p99, max, and how many iterations overran by more than a whole period (stalls of the
    process, not slow cycles)."""
    return {
        "loop_median_us": float(np.median(work)),
        "loop_p99_us": float(np.percentile(work, 99)),
        "loop_max_us": float(work.max()),
        "loop_stalls": int(np.count_nonzero(work > 2e6 * period)),
    }


def link_statistics(receive_us: np.ndarray) -> dict[str, float]:
    """The slave loop's receive slice (the link's poll, µs): median, p99 and max."""
    if not len(receive_us):
        return {}
    return {
        "link_median_us": float(np.median(receive_us)),
        "link_p99_us": float(np.percentile(receive_us, 99)),
        "link_max_us": float(receive_us.max()),
    }


def write_outputs(
    out_dir: Path,
    signals: dict[str, np.ndarray],
    metrics: dict,
    settings: ControllerSettings,
    dt: float,
    scenario: Scenario | None = None,
) -> dict[str, Path]:
    """metrics.json, the four plots and log.mcap into ``out_dir`` (the log's ``/metrics`` message adds
    the force scale, the rotation and the scenario, so that the log alone can be re-plotted or
    exported)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out_dir / "metrics.json", "log": out_dir / "log.mcap"}
    paths["metrics"].write_text(json.dumps(metrics, indent=2) + "\n")
    for path in plot_run(
        signals, out_dir, settings.force.scale, settings.retarget.rotation_matrix, dt, metrics
    ):
        paths[path.stem] = path
    write_log(
        paths["log"],
        signals,
        metrics
        | {
            "force_scale": settings.force.scale,
            "rotation": settings.retarget.rotation_matrix.ravel().tolist(),
        }
        | ({"scenario": scenario.to_dict()} if scenario is not None else {}),
    )
    return paths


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
