"""The one assembly of the slave (wbc/runtime/slave_station.py): what a run logs is what the arm did,
in the signals and order the log promises; the builder owns its link; leaving the loop parks a real
arm whatever ended it; one dispatch decides what each kind of backend is sent."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from _scenarios import without_plots

from robots.interfaces import ArmCommand
from robots.model import load_robot
from robots.obstacles import Obstacle, as_modelled
from sim.network import ImpairedLink, NetworkConfig
from sim.scenario import load_scenario, parse_obstacles
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld, StartInsideObstacleError, Table
from wbc.control.controller import TeleopController
from wbc.control.settings import ControllerSettings
from wbc.control.torque import TorqueController
from wbc.link.udp import UdpLink
from wbc.record.log import read_log
from wbc.runtime.master_station import MasterStation
from wbc.runtime.session import run_sim
from wbc.runtime.slave_station import SlaveStation, build_slave

SCENARIOS = Path(__file__).resolve().parents[1] / "sim" / "scenarios"
#: The /cycle signals of a fast simulated run, in the log's order: a public interface (README,
#: "Outputs of a run"), the station's (t … force_gate), the master station's in the same loop, the
#: clearances computed after the run.
FAST_SIM_SIGNALS = (
    "t", "q", "dq", "q_ik", "q_ref", "dq_ref", "ddq_ref", "ddq_limit", "tau", "target_pos", "target_rot",
    "ik_target_pos", "press_force", "ee_pos", "ee_rot", "engaged", "hold", "ik_ok", "governed", "touching",
    "wrench", "wrench_est", "payload_est", "operator_force", "master_pos", "master_rot", "surface_normal",
    "surface_offset", "contact_force", "cycle_us", "stage_us", "master_command", "link_us", "force_scale",
    "force_gate", "master_force", "po_energy", "obstacle_distance", "self_distance",
)  # fmt: skip


@pytest.fixture(scope="module")
def pressed(tmp_path_factory):
    """The packaged press's first 3.2 s unpaced (the tool on the block from 2.9 s), with its log."""
    out = tmp_path_factory.mktemp("pressed")
    scenario = dataclasses.replace(load_scenario(SCENARIOS / "press_hold.json"), duration=3.2)
    with without_plots():
        run = run_sim(scenario, out, fast=True, progress=False)
    return scenario, run, out / "log.mcap"


def test_the_log_holds_the_promised_signals_in_their_order(pressed):
    _, run, log = pressed
    signals, metrics = read_log(log)
    assert tuple(signals) == FAST_SIM_SIGNALS == tuple(run.signals)
    assert {"force_scale", "rotation", "scenario"} <= set(metrics)  # enough to re-plot or export it


def test_the_logged_arm_is_the_twins_own_response_to_the_logged_torques(pressed):
    """An independent path: a fresh twin of the scenario, driven open-loop with the logged torques, must
    measure the logged joints and feel the logged contact force at every cycle, bit for bit — the
    assembly records what the arm measured and was sent, in the cycle it happened."""
    scenario, run, _ = pressed
    s = run.signals
    world = MujocoWorld(scenario.obstacles, control_dt=1e-3, table=Table(), kit=scenario.robot.kit())
    world.reset(np.array(scenario.robot.q0))
    command = ArmCommand()
    contact = np.empty((len(s["t"]), 3))
    for k in range(len(s["t"])):
        state = world.read()
        assert np.array_equal(state.q, s["q"][k]) and np.array_equal(state.dq, s["dq"][k]), k
        command.tau[:] = s["tau"][k]
        world.write(command)
        world.step()
        contact[k] = world.contact_force()
    np.testing.assert_array_equal(contact, s["contact_force"])
    assert contact.max() > 5.0  # it did press the block


def test_the_assembled_run_is_the_pieces_composed_by_hand(pressed):
    """An independent assembly of the same session from the library's pieces, as ``run_sim`` composed
    them before there was a builder: the twin, the controller told the modelled obstacles and the table
    slab, the master station from explicit settings, both over loopback UDP on the simulated clock, one
    unpaced loop. Every cycle it produces must be the assembled run's, bit for bit: the builder wires
    the same session (settings, cell, clock, order of the cycle), it adds nothing and drops nothing."""
    scenario, run, _ = pressed
    s = run.signals
    settings = ControllerSettings().with_overrides(scenario.controller, retarget=scenario.retarget.given())
    dt, table = settings.dt, Table()
    world = MujocoWorld(scenario.obstacles, control_dt=dt, table=table, kit=scenario.robot.kit())
    world.reset(np.array(scenario.robot.q0))
    world.check_start()
    slab = Obstacle(
        "table", "box", np.array([table.center_x, table.center_y, -0.01]),
        np.array([table.size_x, table.size_y, 0.02]),
    )  # fmt: skip
    arm = load_robot().carrying(scenario.robot.declared_payload)
    controller = TeleopController(arm, settings, (*as_modelled(scenario.obstacles), slab))
    now = np.zeros(1)
    clock, net = (lambda: float(now[0])), NetworkConfig()
    slave_end = UdpLink.slave_end(clock=clock, max_age=0.05)
    touch = SimulatedTouch(scenario.master.waypoints)
    master = MasterStation(
        touch,
        ImpairedLink(UdpLink.master_end(slave_end.address, clock=clock, max_age=0.05), net),
        dt,
        settings.force.passivity,
        advance=touch.step,
        damping=settings.master.damping,
        surface_stiffness=settings.master.surface_stiffness,
        surface_damping=settings.master.surface_damping,
    )
    station = SlaveStation(controller, world, ImpairedLink(slave_end, net), advance=world.step)
    # The builder reads the arm once more, to bind the recorder to its state buffer; the kit's effort
    # sensor draws its noise on every read, so the reads before cycle 0 are part of the run.
    world.read()
    station.start()
    n = len(s["t"])
    assert n == round(scenario.duration / dt)
    own = {name: np.empty((n, s[name].shape[1])) for name in ("q", "q_ref", "tau", "ee_pos", "master_force")}
    own["contact_force"], flags = np.empty((n, 3)), np.empty((n, 6))
    try:
        for k in range(n):
            now[0] = k * dt
            master.tick(now[0])
            station.tick(now[0])
            out = controller.output
            for name, value in (("q", station.state.q), ("q_ref", controller.joint_reference.reference.q),
                                ("tau", out.command.tau), ("ee_pos", out.tool_position),
                                ("master_force", master.rendered)):  # fmt: skip
                own[name][k] = value
            own["contact_force"][k] = world.contact_force()
            flags[k] = out.flags
    finally:
        master.link.close()
        station.link.close()
    for name, value in own.items():
        np.testing.assert_array_equal(value, s[name], err_msg=name)
    logged = np.hstack([s[name] for name in ("engaged", "hold", "ik_ok", "governed", "touching")])
    np.testing.assert_array_equal(flags[:, [0, 1, 2, 4, 5]], logged)
    assert s["touching"].any() and s["engaged"].any()  # the run did engage and press


class _Link:
    """A link end that only notes that it was closed."""

    closed = False

    def close(self) -> None:
        self.closed = True


def test_the_builder_closes_its_link_when_the_arm_cannot_be_set_up():
    """A twin whose start lies inside an obstacle is refused; the link handed over is closed, not leaked,
    and a link to be opened once the arm is ready is not opened at all."""
    inside = {"name": "block", "type": "box", "pos": [0.3, 0.0, 0.3], "size": [0.4, 0.4, 0.4]}
    scenario = dataclasses.replace(load_scenario(None), obstacles=parse_obstacles([inside]))
    link = _Link()
    with pytest.raises(StartInsideObstacleError):
        build_slave(scenario, link, np.zeros(1))
    assert link.closed
    opened: list[_Link] = []  # handed an opener instead (teleop slave), it never opens the link
    with pytest.raises(StartInsideObstacleError):
        build_slave(scenario, lambda: opened.append(_Link()) or opened[-1], np.zeros(1))
    assert not opened


def test_one_dispatch_sends_each_backend_what_it_closes_its_loops_on():
    """fill_command against the torque layer's two laws called directly on an identical torque layer."""
    robot = load_robot()
    rng = np.random.default_rng(7)
    q, dq, q_ref, dq_ref, ddq_ref = (
        rng.uniform(-0.5, 0.5, 6) + (1.0 if i % 2 == 0 else 0.0) for i in range(5)
    )
    dispatched, direct = TorqueController(robot), TorqueController(robot)
    command = dispatched.fill_command(ArmCommand(), False, q_ref, dq_ref, ddq_ref, q, dq)  # MuJoCo: τ only
    np.testing.assert_array_equal(command.tau, direct.compute(q, dq, q_ref, dq_ref, ddq_ref))
    assert np.isnan(command.q).all() and np.isnan(command.dq).all()
    command = dispatched.fill_command(ArmCommand(), True, q_ref, dq_ref, ddq_ref, q, dq)  # HEBI: set-points
    np.testing.assert_array_equal(command.tau, direct.feedforward_effort(q, dq_ref, ddq_ref))
    np.testing.assert_array_equal(command.q, q_ref)
    np.testing.assert_array_equal(command.dq, dq_ref)
    for position_command in (False, True):  # no feedback: the feed-forward at the reference
        command = dispatched.fill_command(ArmCommand(), position_command, q_ref, dq_ref, ddq_ref)
        np.testing.assert_array_equal(command.tau, direct.feedforward_effort(q_ref, dq_ref, ddq_ref))


def test_a_fault_in_a_real_arms_loop_parks_it_before_it_is_released(monkeypatch, capfd):
    """The assembled real arm (hebi-py's imitation group, not hardware: its feedback echoes the last
    command) with its reference moving when a hook of the loop raises: the error comes out, after the
    arm was braked to rest and held, and only then released."""
    pytest.importorskip("hebi")
    from test_hebi_backend import imitation_group
    from test_park import Q0, Recording

    from robots.devices.hebi import HebiBackend
    from wbc.runtime.arm_config import load_arm_config

    arms: list[Recording] = []

    def connect(**_: object) -> Recording:
        arm = Recording(HebiBackend(imitation_group(), feedback_hz=1000.0))
        arm.backend.write(ArmCommand(tau=np.zeros(6), q=Q0.copy(), dq=np.zeros(6)))
        arms.append(arm)
        return arm

    monkeypatch.setattr(HebiBackend, "connect", staticmethod(connect))
    link = UdpLink.slave_end()
    slave = build_slave(load_arm_config(), link, np.zeros(1))
    reference = slave.controller.joint_reference
    q, v = Q0.copy(), np.array([0.3, -0.2, 0.2, 0.3, 0.3, 0.4])

    def moving(k: int, now: float) -> None:  # the reference the IK would hand over, in full motion
        q[:] += v * 1e-3
        reference.follow(q, v)

    def fault(k: int, now: float) -> None:
        if k == 30:
            raise RuntimeError("injected")

    with pytest.raises(RuntimeError, match="injected"), slave:
        slave.run(cycles=200, after=lambda k, now: (moving(k, now), fault(k, now)))
    arm = arms[0]
    assert arm.events[-1] == ("close",)
    _, dq, _ = arm.writes()
    parking = dq[31:]  # the loop's 31 cycles wrote first (the 31st raised after its write)
    assert np.abs(parking[0]).max() > 0.1 and np.abs(parking[-1]).max() < 1e-12  # braked from motion
    assert "slave stopping (fault): arm parked at rest" in capfd.readouterr().err
    with pytest.raises(OSError):
        link.address  # closed with the loop  # noqa: B018
