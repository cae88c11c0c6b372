"""The MuJoCo slave world as a Backend: scene, timing, wrench conventions, command safety, metrics, frames."""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pytest  # noqa: E402

from robots.interfaces import ArmCommand, Backend  # noqa: E402
from robots.model import load_robot  # noqa: E402
from robots.mujoco_model import BASE_CONTYPE, ENV_CONAFFINITY, ENV_CONTYPE, TABLE_CONAFFINITY  # noqa: E402
from robots.obstacles import Obstacle  # noqa: E402
from sim.kit import KitSpec  # noqa: E402
from sim.world import MujocoWorld, max_static_wrench  # noqa: E402
from wbc.control.torque import TorqueController  # noqa: E402

HOME = np.array([0.0, 1.2, 1.8, 2.2, -1.57, 0.0])
ZERO = np.zeros(6)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def hold(world: MujocoWorld, controller: TorqueController, q_ref: np.ndarray, steps: int, before_step=None):
    """Run the torque layer holding ``q_ref``; ``before_step(k)`` may poke the simulation each cycle."""
    cmd = ArmCommand()
    state = world.read()
    for k in range(steps):
        cmd.tau[:] = controller.compute(state.q, state.dq, q_ref, ZERO, ZERO)
        world.write(cmd)
        if before_step is not None:
            before_step(k)
        world.step()
        state = world.read()
    return state


def test_is_a_backend_with_the_control_period_and_substeps():
    world = MujocoWorld(substeps=4)
    assert isinstance(world, Backend)
    assert world.dt == 0.001 and world.model.opt.timestep == pytest.approx(0.00025)
    world.reset(HOME)
    world.step()
    assert world.data.time == pytest.approx(0.001)
    state = world.read()
    assert state.t == pytest.approx(0.001) and state.q.shape == (6,)


def test_scene_table_floor_and_obstacles():
    keep_out = Obstacle("pillar", "cylinder", pos=np.array([0.3, 0.3, 0.2]), size=np.array([0.05, 0.4]))
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    wall = Obstacle("wall", "box", pos=np.array([0.6, 0.0, 0.2]), size=np.array([0.02, 0.4, 0.3]),
                    rotation=rot, contact=True)  # fmt: skip
    world = MujocoWorld([keep_out, wall])
    m, d = world.model, world.data
    table, floor = m.geom("table"), m.geom("floor")
    assert d.geom_xpos[table.id][2] + m.geom_size[table.id][2] == pytest.approx(0.0)  # top = base plane
    assert d.geom_xpos[floor.id][2] == pytest.approx(-0.75)
    pillar, box = m.geom("obstacle/pillar").id, m.geom("obstacle/wall").id
    np.testing.assert_allclose(m.geom_size[pillar][:2], [0.05, 0.2])
    np.testing.assert_allclose(m.geom_size[box], [0.01, 0.2, 0.15])
    np.testing.assert_allclose(d.geom_xmat[box].reshape(3, 3), rot, atol=1e-12)
    assert m.geom_rgba[pillar][3] < 1.0 and m.geom_rgba[box][3] == 1.0
    for g in (pillar, box, floor.id):
        assert (m.geom_contype[g], m.geom_conaffinity[g]) == (ENV_CONTYPE, ENV_CONAFFINITY)
    # the links turned by the first joint alone stand on the table: they meet obstacles, not the table
    assert (m.geom_contype[table.id], m.geom_conaffinity[table.id]) == (ENV_CONTYPE, TABLE_CONAFFINITY)
    assert not TABLE_CONAFFINITY & BASE_CONTYPE and ENV_CONAFFINITY & BASE_CONTYPE
    with pytest.raises(ValueError, match="pillar"):
        MujocoWorld([keep_out, keep_out])


def test_wrench_is_the_environment_force_on_the_tool_in_the_base_frame(robot):
    """A known external wrench applied to the tool body is read back exactly: sign, frame and point."""
    world = MujocoWorld(kit=KitSpec.ideal())
    world.reset(HOME)
    tool_body = world.model.site_bodyid[world.model.site("tool").id]
    applied = np.array([3.0, -2.0, 5.0, 0.1, 0.2, -0.1])

    def push(k):
        world.data.xfrc_applied[tool_body] = applied

    state = hold(world, TorqueController(robot), HOME, 300, push)
    # xfrc_applied acts at the tool body's centre of mass, not at the tool point: moment transport.
    lever = world.data.xipos[tool_body] - world.tool_position
    assert np.linalg.norm(lever) > 0.01
    expected = np.concatenate([applied[:3], applied[3:] + np.cross(lever, applied[:3])])
    np.testing.assert_allclose(state.wrench, expected, atol=1e-6)
    # The site frame is not the base frame here, so the raw sensor differs from the answer.
    assert np.linalg.norm(world.data.sensordata[:3] + applied[:3]) > 1.0


def test_the_default_twin_is_the_real_kit_without_a_wrist_sensor(robot):
    """By default the twin has what the A-2085-06 has: no wrist sensor (its wrench is NaN however hard
    the tool is pushed), efforts read through the modules' springs, a 2 ms actuation delay."""
    world = MujocoWorld()
    assert world.kit == KitSpec() and not world.kit.wrist_sensor and world.effort_sensor is not None
    world.reset(HOME)
    tool_body = world.model.site_bodyid[world.model.site("tool").id]
    state = hold(world, TorqueController(robot), HOME, 50, lambda k: world.data.xfrc_applied.__setitem__(
        tool_body, [0.0, 0.0, -20.0, 0.0, 0.0, 0.0]))  # fmt: skip
    assert np.all(np.isnan(state.wrench))
    assert world.kit.delay_cycles(world.dt, world.robot.arm.actuation_delay_s) == 2


@pytest.mark.parametrize("delay_ms", [0.0, 1.0, 5.0])
def test_a_command_acts_the_actuation_delay_after_it_is_written(delay_ms):
    """A torque pulse written at cycle 10 is the one MuJoCo applies exactly delay/dt cycles later; until
    the first command lands the arm is held against gravity."""
    world = MujocoWorld(kit=KitSpec(actuation_delay_s=1e-3 * delay_ms))
    world.reset(HOME)
    hold_torque = world.data.qfrc_bias[:6].copy()
    pulse = hold_torque + np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])
    applied = []
    for k in range(20):
        world.write(ArmCommand(tau=pulse if k == 10 else hold_torque))
        world.step()
        applied.append(world.data.ctrl[1])
    lag = int(round(delay_ms))
    assert np.argmax(applied) == 10 + lag and applied[10 + lag] == pytest.approx(pulse[1])
    np.testing.assert_allclose(np.delete(applied, 10 + lag), hold_torque[1])


def test_a_payload_weighs_on_the_twin_as_the_model_says(robot):
    """0.4 kg, 30 mm along the tool frame: the twin's gravity torques at three poses are Pinocchio's for
    the arm carrying that payload (robots.payload.with_payload), and differ from the bare arm's."""
    from robots.payload import Payload

    payload = Payload(0.4, (0.01, -0.02, 0.03))
    world = MujocoWorld(kit=KitSpec.ideal(payload=payload))
    loaded = robot.carrying(payload)
    for q in (HOME, HOME + 0.3, np.array([0.4, 0.9, 1.5, 1.0, -1.0, 0.7])):
        world.reset(q)
        bias = world.data.qfrc_bias[:6]
        expected = pin.computeGeneralizedGravity(loaded.model, loaded.model.createData(), q)
        np.testing.assert_allclose(bias, expected, atol=1e-7)
        bare = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), q)
        assert np.abs(bias - bare).max() > 0.05


def test_implausible_wrench_is_flagged_and_not_passed_on(robot):
    world = MujocoWorld(kit=KitSpec.ideal())
    world.reset(HOME)
    force_bound, torque_bound = world.wrench_limit
    static_force, static_torque = max_static_wrench(robot.limits.effort)
    assert (force_bound, torque_bound) == pytest.approx((10 * static_force, 10 * static_torque))
    tool_body = world.model.site_bodyid[world.model.site("tool").id]
    controller = TorqueController(robot)

    def spike(k):
        world.data.xfrc_applied[tool_body] = [1.2 * force_bound, 0, 0, 0, 0, 0] if k == 9 else 0.0

    state = hold(world, controller, HOME, 10, spike)
    assert np.all(np.isnan(state.wrench)) and world.counters.rejected_wrench == 1
    world.data.xfrc_applied[tool_body] = 0.0
    world.step()
    state = world.read()
    assert np.all(np.isfinite(state.wrench)) and world.counters.rejected_wrench == 1


def test_contact_wrench_from_mujoco_contacts_matches_the_sensor(robot):
    """Tool held against a block it starts 5 mm into; sensor and mj_contactForce agree in steady state."""
    world = MujocoWorld()
    world.reset(HOME)
    tool = world.tool_position.copy()
    centre = tool - [0.0, 0.0, 0.05 + 0.015 - 0.005]  # top face 5 mm above the tool sphere's bottom
    block = Obstacle("block", "box", pos=centre, size=np.array([0.1, 0.1, 0.1]), contact=True)
    world = MujocoWorld([block], kit=KitSpec.ideal())
    world.reset(HOME)
    state = hold(world, TorqueController(robot), HOME, 2000)
    contact = world.contact_wrench()
    assert contact[2] > 0.3, f"the block pushes the tool up: {contact}"
    assert world.arm_contacts() == 0
    np.testing.assert_allclose(state.wrench, contact, atol=0.02 * np.linalg.norm(contact[:3]))
    np.testing.assert_array_equal(world.contact_force(), contact[:3])


def test_non_finite_command_is_rejected_and_the_arm_held(robot):
    world = MujocoWorld()
    world.reset(HOME)
    start = world.tool_position.copy()
    nan = ArmCommand(tau=np.full(6, np.nan))
    for _ in range(1000):
        world.write(nan)
        world.step()
    assert world.counters.rejected_commands == 1000
    assert np.linalg.norm(world.tool_position - start) < 1e-3
    world.reset(HOME)
    for _ in range(300):  # the unsafe alternative, zero torque, drops the arm
        world.write(ArmCommand())
        world.step()
    assert np.linalg.norm(world.tool_position - start) > 0.01


def test_torque_is_clipped_and_read_as_what_the_links_receive(robot):
    """The clipped torque acts; the exact effort reading is what the joints pass on to the links after
    the rotors and gearboxes, the link-side rnea of the step's motion (Pinocchio, no armature)."""
    world = MujocoWorld(kit=KitSpec.ideal())
    world.reset(HOME)
    world.write(ArmCommand(tau=np.array([100.0, -100.0, 1.0, 0.5, -5.0, 0.0])))
    world.step()
    np.testing.assert_array_equal(world.data.actuator_force, [20.0, -38.0, 1.0, 0.5, -2.5, 0.0])
    assert world.counters.clipped_commands == 1
    ddq = world.data.qacc[:6].copy()  # the step's acceleration, from rest at HOME
    expected = pin.rnea(robot.model, robot.model.createData(), HOME, ZERO, ddq)
    np.testing.assert_allclose(world.read().tau, expected, atol=1e-6)
    assert np.abs(world.read().tau - world.data.actuator_force).max() > 1.0  # the rotors' share is real
    with pytest.raises(ValueError, match="tau"):
        world.write(ArmCommand(tau=np.zeros(5)))
    with pytest.raises(ValueError, match="q0"):
        world.reset(np.full(6, np.nan))


def test_sensor_noise_has_the_asked_spread():
    world = MujocoWorld(kit=KitSpec(wrist_sensor=True, effort_noise=0.02), wrench_noise=0.1, seed=1)
    world.reset(HOME)
    world.write(ArmCommand(tau=world.data.qfrc_bias[:6].copy()))
    world.step()
    reads = np.array([world.read().tau.copy() for _ in range(4000)])
    np.testing.assert_allclose(reads.std(axis=0), 0.02, rtol=0.05)
    wrenches = np.array([world.read().wrench.copy() for _ in range(4000)])
    np.testing.assert_allclose(wrenches.std(axis=0), 0.1, rtol=0.05)


def test_distances_to_obstacles_are_the_closest_approach():
    world = MujocoWorld()
    world.reset(HOME)
    tool = world.tool_position.copy()
    centre = tool + [0.0, 0.0, -0.1]
    ball = Obstacle("ball", "sphere", pos=centre, size=np.array([0.03]))
    touchable = Obstacle("touchable", "sphere", pos=centre, size=np.array([0.03]), contact=True)
    world = MujocoWorld([ball, touchable])
    world.reset(HOME)
    keep_out, contact = world.distances()
    # The tool sphere (r = 15 mm) hangs straight above the ball: the analytic gap is the closest one.
    assert keep_out == pytest.approx(0.1 - 0.015 - 0.03, abs=1e-9)
    # A contact obstacle leaves the tool out: the next closest link is further away.
    assert contact > keep_out + 0.005


def test_offscreen_frames(tmp_path):
    from sim.render import FrameRecorder

    world = MujocoWorld([Obstacle("ball", "sphere", pos=np.array([0.4, 0.0, 0.1]), size=np.array([0.05]))])
    try:
        recorder = FrameRecorder(world.model, tmp_path, width=160, height=120, fps=50, video=False)
    except Exception as error:  # no OpenGL context (EGL) on this machine
        pytest.skip(f"offscreen rendering unavailable: {error}")
    world.reset(HOME)
    for _ in range(100):  # 0.1 s at 50 fps: 5 frames
        world.step()
        recorder.capture(world.data)
    first = recorder.render(world.data).copy()
    world.reset(np.zeros(6))
    second = recorder.render(world.data).copy()
    paths = recorder.close()
    assert len(paths) == 5 and all(p.suffix == ".png" for p in paths)
    import matplotlib.image

    image = matplotlib.image.imread(paths[0])  # an independent PNG decoder
    assert image.shape == (120, 160, 3) and image.std() > 0.01
    assert np.abs(first.astype(float) - second).mean() > 1.0  # the arm moved in the picture
    mujoco.mj_forward(world.model, world.data)


def test_viewer_is_skipped_without_a_display(monkeypatch):
    """Asked for a viewer where there is no display, the world never launches MuJoCo's viewer and runs
    exactly as a world without one: the same commands give the same states; it closes cleanly."""
    import types

    launched = []
    stub = types.ModuleType("mujoco.viewer")
    stub.launch_passive = lambda *args, **kwargs: launched.append(args)  # what a display would open
    monkeypatch.setitem(sys.modules, "mujoco.viewer", stub)
    monkeypatch.setattr(mujoco, "viewer", stub, raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    worlds = [MujocoWorld(viewer=True), MujocoWorld()]
    command = ArmCommand()
    command.tau[:] = [0.0, 2.0, -1.0, 0.5, 0.0, 0.1]
    states = []
    for world in worlds:
        world.reset(HOME)
        for _ in range(50):
            world.write(command)
            world.step()
        states.append(world.read().q.copy())
        world.close()
        world.close()  # idempotent
    assert launched == []
    np.testing.assert_array_equal(states[0], states[1])
    assert np.abs(states[0] - HOME).max() > 1e-4  # the arm moved: the comparison saw physics run
