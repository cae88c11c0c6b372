"""The slave: its station, its signals, and the one assembly of it that every run uses.

- :class:`SlaveStation` — one cycle: the link's newest master sample → the
  :class:`~wbc.control.controller.TeleopController` → the backend; the force and the touched plane → link.
- Its signals: :func:`station_signals` is what a run records of it, the log's ``/cycle`` signals in their
  column order (a public interface: README, "Outputs of a run"); :func:`live_signals` what the live view
  shows (:mod:`wbc.runtime.live_view`).
- Its assembly: :func:`build_slave` takes what the arm is — a :class:`~sim.scenario.Scenario` (its MuJoCo
  twin) or an :class:`~wbc.runtime.arm_config.ArmConfig` (the real arm) — and the slave's end of the
  link, and returns a :class:`SlaveLoop`, ready: the arm (:func:`open_arm`), its controller told about
  its cell, the station, a recorder bound to :func:`station_signals`, the live view if asked.
  :meth:`SlaveLoop.run` drives it on the one loop driver (:func:`~wbc.timing.loop.run_loop`); leaving
  it (``with``) parks a real arm before its modules are released (:mod:`wbc.runtime.park`) and closes
  everything, whatever ended the loop. Its outputs go through :func:`wbc.record.outputs.write_outputs`.

The simulated session (:func:`wbc.runtime.session.run_sim`), ``teleop slave``
(:func:`wbc.runtime.remote.run_slave`) and the examples are calls to :func:`build_slave`; the robot model
and the twin's builder are its parameters.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from robots.interfaces import Backend
from robots.model import RobotModel, arm_facts, load_robot
from robots.numerics.finite import all_finite
from robots.obstacles import Obstacle, as_modelled
from sim.network import ImpairedLink
from sim.scenario import Scenario
from sim.world import MujocoWorld, Table, scene_spec
from wbc.control.controller import Flag, Mode, TeleopController
from wbc.control.settings import ControllerSettings
from wbc.link.endpoint import LinkEndpoint
from wbc.link.packets import SlaveFeedback, Status
from wbc.record.live import LiveReport, LiveStream
from wbc.record.outputs import RECORDING
from wbc.record.recorder import Recorder
from wbc.runtime.arm_config import ArmConfig, check_measured_start
from wbc.runtime.force_control import apply_force_control
from wbc.runtime.live_view import LiveOptions, open_live
from wbc.runtime.park import park
from wbc.timing.loop import LoopResult, Schedule, run_loop
from wbc.timing.stop import StopRequest

#: The slave's end of the link: UDP or Zenoh, or either behind a simulated network's impairments.
SlaveLink = LinkEndpoint | ImpairedLink
#: Opens the slave's end of the link, once the arm is ready (:func:`build_slave`).
LinkOpener = Callable[[], SlaveLink]
#: A recorded signal: a live buffer, or a getter for a scalar.
Signal = np.ndarray | Callable[[], float]
#: How a scenario's twin is built: (scenario, control period, table) → the world, reset at its start.
TwinBuilder = Callable[[Scenario, float, Table], MujocoWorld]
#: A loop's hook, called each cycle with its index and time: ``hook(k, now)``.
Hook = Callable[[int, float], object]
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
        link: SlaveLink,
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


# ---------------------------------------------------------------------------------------- its signals
def station_signals(
    station: SlaveStation,
    t: np.ndarray,
    contact_force: np.ndarray | None = None,
    world: MujocoWorld | None = None,
) -> dict[str, Signal]:
    """What a run records of ``station`` each cycle (:mod:`wbc.record.metrics` names them), name → live
    buffer or scalar getter, in the log's column order: the run's clock ``t`` (s), the measured and
    reference joints, the torque, the target and the tool, the flags, the contact and the master's
    sample, the true ``contact_force`` when the arm is simulated (None: a real arm), the poses of the
    twin ``world``'s objects, the gripper's command and opening (an arm with one), the timings, the
    force renderer's scale and gate."""
    controller = station.controller
    out = controller.output
    reference = controller.joint_reference.reference
    force = controller.force
    state = station.backend.read()  # the backend refills this same object every cycle
    signals: dict[str, Signal] = {
        "t": t,
        "q": state.q,
        "dq": state.dq,
        "q_ik": controller.ik_configuration.q,
        "q_ref": reference.q,
        "dq_ref": reference.dq,
        "ddq_ref": reference.ddq,
        "ddq_limit": out.acceleration_limit,
        "tau": out.command.tau,
        "target_pos": out.target_position,
        "target_rot": out.target_rotation,
        "ik_target_pos": out.ik_target_position,
        "press_force": out.press_force,
        "ee_pos": out.tool_position,
        "ee_rot": out.tool_rotation,
        "engaged": out.flag(Flag.ENGAGED),
        "hold": out.flag(Flag.HOLD),
        "ik_ok": out.flag(Flag.IK_OK),
        "governed": out.flag(Flag.GOVERNED),
        "touching": out.flag(Flag.TOUCHING),
        "wrench": out.wrench,
        "wrench_est": out.wrench_estimate,
        "payload_est": out.payload_estimate,
        "operator_force": out.operator_force,
        "master_pos": out.master_position,
        "master_rot": out.master_rotation,
        "surface_normal": out.surface_normal,
        "surface_offset": out.surface_offset,
    }
    if contact_force is not None:
        signals["contact_force"] = contact_force
    if world is not None and len(world.objects):
        signals["objects_pos"], signals["objects_rot"] = world.object_pos, world.object_rot
    if controller.gripper is not None:
        signals["gripper"], signals["gripper_pos"] = out.gripper, state.gripper
    signals.update(
        cycle_us=out.compute_us,
        stage_us=out.stage_us,
        master_command=out.master_force,  # what the slave commands the Touch to render
        link_us=station.link_us,
        force_scale=lambda: force.force_scale,
        force_gate=lambda: force.gain,
    )
    return signals


def live_signals(
    station: SlaveStation, contact_force: np.ndarray | None = None, world: MujocoWorld | None = None
) -> dict[str, np.ndarray]:
    """What the live view shows of ``station`` (:data:`wbc.record.live.LIVE_SIGNALS`, but ``loop_us``):
    the measured and reference joints, the target and the tool, the true contact force (NaN on a real
    arm), the reflected and commanded forces, the clutch and hold flags, the cycle's compute time, and
    the poses of the twin ``world``'s objects."""
    out = station.controller.output
    signals = {
        "q": station.state.q,  # the backend refills this same object every cycle
        "q_ref": station.controller.joint_reference.reference.q,
        "target_pos": out.target_position,
        "target_rot": out.target_rotation,
        "ee_pos": out.tool_position,
        "contact_force": contact_force if contact_force is not None else np.full(3, np.nan),
        "wrench_force": out.wrench[:3],
        "master_force": out.master_force,
        "engaged": out.flag(Flag.ENGAGED),
        "hold": out.flag(Flag.HOLD),
        "cycle_us": out.compute_us,
    }
    if world is not None and len(world.objects):
        signals["objects_pos"], signals["objects_rot"] = world.object_pos, world.object_rot
    return signals


# ------------------------------------------------------------------------------------------ the arm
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


@dataclass
class SlaveArm:
    """The arm a slave drives and its controller, told about the arm's cell: the backend, the cell's
    obstacles (the scene's and a dataset's), the table, the twin's world (None: the real arm), and what
    the run's log says the arm was (``{"scenario": …}`` or ``{"arm_config": …}``)."""

    backend: Backend
    controller: TeleopController
    cell: tuple[Obstacle, ...]
    table: Table
    world: MujocoWorld | None
    described: dict[str, object]

    @property
    def advance(self) -> Callable[[], object] | None:
        """Steps the twin's physics by one period (None: a real arm moves by itself)."""
        return self.world.step if self.world is not None else None

    def scene(self) -> mujoco.MjModel:
        """The MuJoCo model of the arm in its cell: the twin's own, or, for the real arm, the one its
        simulation would run."""
        return (
            self.world.model if self.world is not None else scene_spec(self.cell, table=self.table).compile()
        )


def open_arm(cell: Scenario | ArmConfig, robot: RobotModel, twin: TwinBuilder = build_twin) -> SlaveArm:
    """The arm ``cell`` describes, ready to be commanded. A scenario: its twin (``twin``), with the
    scenario's settings and the controller of :func:`twin_controller`. An arm config: the HEBI arm it
    names (:meth:`~robots.devices.hebi.HebiBackend.connect`), its settings and payload, the controller
    sending position set-points and the feed-forward effort — refused, after a first measurement and
    before anything is sent, if it stands inside one of the config's obstacles."""
    table = Table()
    if isinstance(cell, Scenario):
        settings = controller_settings(cell)
        world = twin(cell, settings.dt, table)
        controller = twin_controller(cell, settings, robot, table)
        return SlaveArm(world, controller, cell.obstacles, table, world, {"scenario": cell.to_dict()})
    from robots.devices.hebi import HebiBackend

    arm = HebiBackend.connect(**cell.connect_options())
    try:
        check_measured_start(arm.read().q, cell.obstacles)
        controller = TeleopController(
            robot.carrying(cell.payload), cell.settings, cell.obstacles, position_command=True
        )
    except BaseException:
        arm.close()
        raise
    return SlaveArm(arm, controller, cell.obstacles, table, None, {"arm_config": cell.source})


# ------------------------------------------------------------------------------------- the assembly
class SlaveLoop:
    """A slave assembled and ready (:func:`build_slave`): run it with :meth:`run` inside ``with``.

    Leaving the ``with`` block parks a real arm — why the loop ended (its duration, a signal, a fault)
    named in parking's line — and then closes the recorder, the arm, the link and the live view, in
    that order, each even if one before it fails. :meth:`signals` is the recording."""

    def __init__(
        self,
        arm: SlaveArm,
        station: SlaveStation,
        recorder: Recorder,
        t: np.ndarray,
        loop_us: np.ndarray | None,
        stream: LiveStream | None,
    ) -> None:
        self.arm = arm
        self.station = station
        self.recorder = recorder
        self.t = t
        #: Each paced loop iteration's work (µs), known after its row is recorded (None: unpaced).
        self.loop_us = loop_us
        self.stream = stream
        #: What the live view's process reported at its close (None: no live view, or it died).
        self.live_report: LiveReport | None = None
        self._stop: StopRequest | None = None
        self._closed = False

    @property
    def controller(self) -> TeleopController:
        return self.station.controller

    @property
    def world(self) -> MujocoWorld | None:
        return self.arm.world

    def about(self) -> dict[str, object]:
        """What the run was, for its log beside the metrics: the force scale and the rotation it ran
        with (enough to re-plot it), and its scenario or arm config."""
        settings = self.controller.settings
        return {
            "force_scale": settings.force.scale,
            "rotation": settings.retarget.rotation_matrix.ravel().tolist(),
        } | self.arm.described

    def run(
        self,
        *,
        cycles: int | None = None,
        duration: float | None = None,
        stop: StopRequest | None = None,
        start: float | None = None,
        before: Hook | None = None,
        after: Hook | None = None,
    ) -> LoopResult:
        """Run the loop until ``cycles`` are done, ``duration`` has passed since ``start`` or ``stop`` is
        requested (:func:`~wbc.timing.loop.run_loop`: paced at the control period, each iteration's work
        recorded as ``loop_us``, the recording written in the slack of each period; unpaced, cycle k at
        k·dt). Each cycle: ``before(k, now)`` (where the caller sets ``t`` and runs what shares the loop,
        a master station), the station's cycle, the twin's contact force, the recorder's row, the live
        frame, then ``after(k, now)``."""
        station, recorder, stream, t = self.station, self.recorder, self.stream, self.t
        contact = self.world.contact_wrench if self.world is not None else None

        def step(k: int, now: float) -> None:
            if before is not None:
                before(k, now)
            station.tick(now)
            if contact is not None:
                contact()
            recorder.record()
            if stream is not None:
                stream.tick(t[0])
            if after is not None:
                after(k, now)

        loop_us = self.loop_us

        def after_work(work_s: float) -> None:
            loop_us[0] = 1e6 * work_s
            recorder.complete()

        self._stop = stop
        return run_loop(
            step,
            self.controller.dt,
            Schedule.RESTART if loop_us is not None else Schedule.FREE,
            cycles=cycles,
            duration=duration,
            stop=stop,
            start=start,
            after_work=after_work if loop_us is not None else None,
            idle=recorder.flush_block,
        )

    def signals(self) -> dict[str, np.ndarray]:
        """Every recorded signal, ``(cycles, k)`` views of the recording (closes the recording)."""
        return self.recorder.series()

    def close(self, why: str) -> None:
        """Park a real arm (``why`` the loop ended, for parking's line), then close everything (class
        docstring); idempotent."""
        if self._closed:
            return
        self._closed = True
        with ExitStack() as closing:
            if self.stream is not None:
                closing.callback(self._close_live)
            closing.callback(self.station.link.close)
            closing.callback(self.arm.backend.close)
            closing.callback(self.recorder.close)
            if self.world is None:  # a real arm: never released while it may move
                park(self.controller, self.arm.backend, f"slave stopping ({why})")

    def _close_live(self) -> None:
        self.live_report = self.stream.close()

    def __enter__(self) -> SlaveLoop:
        return self

    def __exit__(self, kind, error, traceback) -> None:
        requested = self._stop is not None and self._stop.requested
        self.close("fault" if kind is not None else "signal" if requested else "duration over")


def build_slave(
    cell: Scenario | ArmConfig,
    link: SlaveLink | LinkOpener,
    t: np.ndarray,
    *,
    robot: RobotModel | None = None,
    twin: TwinBuilder = build_twin,
    paced: bool = True,
    out_dir: Path | None = None,
    live: LiveOptions | None = None,
    cycles: int | None = None,
    signals: Mapping[str, Signal] | None = None,
) -> SlaveLoop:
    """The slave of ``cell`` on ``link``, ready to run (module docstring); it owns ``link`` from here on,
    and closes it (and the arm) if any of its set-up fails. ``link`` may be a function that opens it
    (:data:`LinkOpener`): it is then called once the arm is ready, so that a master's first packets do
    not wait in a socket nobody reads while the arm is set up, to be refused as stale (``teleop slave``).

    ``t`` is the run's clock signal, a buffer the caller refills each cycle (``SlaveLoop.run``'s
    ``before``). ``robot`` is the arm's model (default a scenario's ``robot.model``, an arm config's the
    A-2085-06), ``twin`` how a scenario's world is
    built. ``paced``: the loop runs in real time and records each iteration's work (``loop_us``).
    ``out_dir``: the recording streams to ``out_dir/recording.f64`` (else a temporary file). ``live``
    opens the live view (``cycles``: the run's length if known). ``signals`` are recorded after the
    station's (:func:`station_signals`): a master station's when it shares the loop, say."""
    if robot is None:
        robot = load_robot(cell.robot.model) if isinstance(cell, Scenario) else load_robot()
    opener = link if callable(link) else None
    with ExitStack() as undo:
        if opener is None:
            undo.callback(link.close)
        arm = open_arm(cell, robot, twin)
        undo.callback(arm.backend.close)
        if opener is not None:
            link = opener()
            undo.callback(link.close)
        station = SlaveStation(arm.controller, arm.backend, link, advance=arm.advance)
        recorder = Recorder(out_dir / RECORDING if out_dir is not None else None)
        contact = arm.world.contact_wrench()[:3] if arm.world is not None else None
        for name, source in (station_signals(station, t, contact, arm.world) | dict(signals or {})).items():
            if callable(source):
                recorder.bind_scalar(name, source)
            else:
                recorder.bind(name, source)
        loop_us = np.zeros(1) if paced else None
        if loop_us is not None:
            recorder.bind_late("loop_us", loop_us)
        recorder.allocate()
        undo.callback(recorder.close)
        stream = None
        if live is not None:
            last_work = (lambda: float(loop_us[0])) if loop_us is not None else (lambda: math.nan)
            shown, controller = live_signals(station, contact, arm.world), arm.controller
            stream = open_live(
                live, shown, controller.robot, controller.settings, arm.scene(), last_work, cycles
            )
        undo.pop_all()
    return SlaveLoop(arm, station, recorder, t, loop_us, stream)
