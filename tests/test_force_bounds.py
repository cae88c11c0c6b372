"""The operator's force scale (issue 19, part 3, row 10): one bound, held by the settings, by the master
when it asks and by the slave when it applies, and said as it is; and a scale set in one session does
not carry into the next operator's."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from _link import handshake

from retarget import haptics
from robots.errors import ConfigurationError
from robots.model import load_robot
from sim.scenario import load_scenario
from sim.touch_sim import SimulatedTouch
from sim.world import MujocoWorld
from wbc.control.controller import TeleopController
from wbc.control.settings import ControllerSettings
from wbc.link.packets import ForceControl, SlaveFeedback, Status
from wbc.link.udp import UdpLink
from wbc.runtime import remote
from wbc.runtime.force_control import ForceRequest, apply_force_control
from wbc.runtime.master_station import MasterStation
from wbc.runtime.operator_keys import SCALE_STEP
from wbc.runtime.slave_station import SlaveStation, controller_settings

KEY = b"0123456789abcdef-shared-key"


def test_the_configured_scale_is_held_to_the_same_bound():
    bound = haptics.MAX_FORCE_SCALE
    assert ControllerSettings.from_dict({"force": {"scale": bound}}).force.scale == bound
    with pytest.raises(ConfigurationError, match=r"controller\.force\.scale must be ≤ 1 "):
        ControllerSettings.from_dict({"force": {"scale": 10.0}})


def test_master_and_slave_hold_one_bound_and_the_master_says_what_it_asked(capsys):
    """The master at the bound presses '+': it asks for the bound (not 1.25 × it) and says so; the
    slave applies the bound and refuses anything above it."""
    bound = haptics.MAX_FORCE_SCALE
    feedback = SlaveFeedback(status=int(Status.FORCE_FEEDBACK))
    feedback.force_scale[0] = bound
    station = SimpleNamespace(feedback_count=1, feedback=feedback, force_request=ForceRequest())
    remote._operator_keys(station, "+", 0.0)
    asked = float(station.force_request.message.force_scale[0])
    assert asked == bound
    assert capsys.readouterr().err.splitlines() == [
        f"teleop: asking the slave for force feedback on, scale {bound:.3f} (its largest)"
    ]
    renderer = haptics.ForceRenderer(force_scale=0.1)
    assert apply_force_control(renderer, station.force_request.message) is True
    assert renderer.force_scale_goal == bound
    above = ForceControl(flags=0)
    above.force_scale[0] = bound * SCALE_STEP
    assert apply_force_control(renderer, above) is False and renderer.force_scale_goal == bound


def test_a_new_session_starts_at_the_configured_force_scale_and_feedback():
    """Operator A sets the scale to 0.4 and feedback off; A's master stops and operator B's starts a
    new session: the slave's renderer heads back to the configured 0.1, feedback on."""
    clock = [100.0]
    scenario = load_scenario(None)
    settings = controller_settings(scenario)
    world = MujocoWorld((), control_dt=settings.dt)
    world.reset(np.array(scenario.robot.q0))
    controller = TeleopController(load_robot(), settings)
    with UdpLink.slave_end(clock=lambda: clock[0], key=KEY) as slave_end:
        slave = SlaveStation(controller, world, slave_end, advance=world.step)

        def run(master: MasterStation, cycles: int) -> None:
            for _ in range(cycles):
                clock[0] += settings.dt
                master.tick(clock[0])
                slave.tick(clock[0])

        def operator() -> MasterStation:
            end = UdpLink.master_end(slave_end.address, clock=lambda: clock[0], key=KEY)
            handshake(end, slave_end)
            touch = SimulatedTouch(scenario.master.waypoints)
            return MasterStation(touch, end, settings.dt, advance=touch.step)

        a = operator()
        run(a, 10)
        a.force_request.request(0.4, False, clock[0])
        run(a, 100)
        assert controller.force.force_scale_goal == 0.4 and not controller.force.enabled
        a.link.close()
        for _ in range(600):  # the slave serves on, A gone for longer than the takeover time
            clock[0] += settings.dt
            slave.tick(clock[0])
        b = operator()
        run(b, 10)
        b.link.close()
    assert slave_end.counters.sessions == 2
    assert controller.force.force_scale_goal == settings.force.scale == 0.1
    assert controller.force.enabled and settings.force.feedback
    assert float(slave.feedback.force_scale[0]) == 0.1  # what B's master is told
