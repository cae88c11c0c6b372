"""Changing the force scale and force feedback on/off while a session runs: the renderer's ramped
setters, the CONTROL message over a real link (resent until acknowledged, authenticated), and what the
slave reports (feedback, recorded signals)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _link import handshake

from retarget.haptics import ForceRenderer
from robots.model import load_robot
from sim.network import ImpairedLink, NetworkConfig
from sim.scenario import load_scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld
from wbc.control.controller import TeleopController
from wbc.link.packets import ControlFlags, ForceControl, Kind, PacketCodec, RejectReason
from wbc.link.udp import UdpLink
from wbc.runtime.force_control import MAX_FORCE_SCALE, apply_force_control
from wbc.runtime.master_station import MasterStation
from wbc.runtime.session import run_sim
from wbc.runtime.slave_station import SlaveStation, controller_settings

KEY = b"0123456789abcdef-shared-key"


def test_a_new_force_scale_ramps_in_and_the_force_never_steps():
    dt = 1e-3
    renderer = ForceRenderer(force_scale=1.0, rate_limit=50.0, ramp_time=0.5)
    contact = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])  # a steady 2 N push on the tool
    for _ in range(3000):
        renderer.update(contact, dt)
    assert np.linalg.norm(renderer.force) == pytest.approx(2.0, rel=1e-6)  # k·|f| with k = 1
    renderer.set_force_scale(0.25)
    scales, forces = [], []
    for _ in range(1500):
        renderer.update(contact, dt)
        scales.append(renderer.force_scale)
        forces.append(renderer.force.copy())
    scales, forces = np.array(scales), np.array(forces)
    steps = np.diff(scales)
    assert np.all(steps <= 0) and np.abs(steps).max() == pytest.approx(0.75 * dt / 0.5)  # linear ramp
    assert scales[499] == pytest.approx(0.25, abs=1e-12) and scales[500] == 0.25  # there after ramp_time
    assert renderer.force_scale_goal == 0.25
    assert np.abs(np.diff(forces, axis=0)).max() <= 50.0 * dt + 1e-12
    assert np.linalg.norm(forces[-1]) == pytest.approx(0.25 * 2.0, rel=1e-6)  # k·|f|, below the limits
    renderer.set_force_feedback(False)
    gates = []
    for _ in range(600):
        renderer.update(contact, dt)
        gates.append(renderer.gain)
    assert gates[-1] == 0.0 and np.all(np.diff(gates) <= 0) and renderer.counters.toggles == 1
    with pytest.raises(ValueError, match="force_scale"):
        renderer.set_force_scale(math.nan)


def test_a_control_message_out_of_range_changes_nothing():
    renderer = ForceRenderer(force_scale=1.0)
    for scale in (0.0, -1.0, MAX_FORCE_SCALE * 2, math.inf):
        control = ForceControl(flags=0)
        control.force_scale[0] = scale
        assert apply_force_control(renderer, control) is False
    assert renderer.force_scale_goal == 1.0 and renderer.enabled


def _stations(clock, key=None, loss=0.0):
    scenario = load_scenario(None)
    settings = controller_settings(scenario)
    world = MujocoWorld((), control_dt=settings.dt)
    world.reset(np.array(scenario.robot.q0))
    controller = TeleopController(load_robot(), settings)
    slave_end = UdpLink.slave_end(clock=clock, key=key)
    master_end = UdpLink.master_end(slave_end.address, clock=clock, key=key)
    handshake(master_end, slave_end)
    touch = SimulatedTouch(scenario.master.waypoints)
    link = ImpairedLink(master_end, NetworkConfig(loss=loss, seed=2)) if loss else master_end
    master = MasterStation(touch, link, settings.dt, advance=touch.step)
    slave = SlaveStation(controller, world, slave_end, advance=world.step)
    return master, slave, master_end, slave_end


@pytest.mark.parametrize("loss", [0.0, 0.6])
def test_the_operators_request_reaches_the_slave_and_comes_back_acknowledged(loss):
    """Over a real link (60 % of the master's packets lost in the second case): the request is resent
    until the slave's feedback shows it, then stops."""
    now = [0.0]
    master, slave, master_end, slave_end = _stations(lambda: now[0], key=KEY, loss=loss)
    with master_end, slave_end:
        for k in range(200):
            now[0] = k * 1e-3
            if k == 50:
                master.force_request.request(0.4, False, now[0])
            master.tick(now[0])
            slave.tick(now[0])
        renderer = slave.controller.force
        assert renderer.force_scale_goal == 0.4 and not renderer.enabled
        assert master.force_request.acknowledged == 1 and not master.force_request.pending
        assert float(master.feedback.force_scale[0]) == 0.4
        controls = slave_end.counters.controls
        assert 1 <= controls <= 20  # resent every 20 ms until acknowledged, then no more
        for k in range(200, 400):
            now[0] = k * 1e-3
            master.tick(now[0])
            slave.tick(now[0])
        assert slave_end.counters.controls == controls


def test_a_control_message_sealed_with_another_key_is_refused():
    now = [0.0]
    master, slave, master_end, slave_end = _stations(lambda: now[0], key=KEY)
    with master_end, slave_end:
        master.tick(0.0)
        slave.tick(0.0)  # the session is confirmed
        forged = ForceControl(flags=int(ControlFlags.FORCE_FEEDBACK))
        forged.force_scale[0] = 5.0
        codec = PacketCodec(Kind.CONTROL, b"fedcba9876543210-other-key!", session=slave_end.session.id)
        master_end.send_bytes(codec.encode(forged, 5, 0.0))
        for k in range(1, 20):
            now[0] = k * 1e-3
            slave.tick(now[0])
        assert slave_end.counters.rejected[RejectReason.AUTH] == 1
        assert slave.controller.force.force_scale_goal != 5.0 and slave_end.counters.controls == 0


def test_the_simulated_session_records_the_force_scale_gate_and_receive_time():
    scenario = load_scenario(None)
    scenario = type(scenario)(**{**scenario.__dict__, "duration": 0.3})
    run = run_sim(scenario, None, fast=True, progress=False)
    for name in ("force_scale", "force_gate", "link_us"):
        assert run.signals[name].shape == (300, 1), name
    assert np.all(run.signals["force_scale"] == controller_settings(scenario).force.scale)
    assert np.all(np.diff(run.signals["force_gate"][:, 0]) >= 0)  # the gate ramps in
    assert 0 < run.metrics["link_median_us"] <= run.metrics["link_p99_us"] <= run.metrics["link_max_us"]
