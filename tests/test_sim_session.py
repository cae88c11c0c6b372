"""The simulated teleoperation session end to end (``teleop sim``, ``run_sim``): the simulated Touch and
the MuJoCo arm over loopback UDP, its master process, the watchdog, impaired networks and passivity
under delay — real MuJoCo physics, real sockets, the real controller. The link's own sessions
(handshakes, attacks) are tests/test_link_sessions.py."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from _cli import run_teleop
from _link import wait_until_bound
from _scenarios import FREE, PRESS

from robots.touch import MAX_FORCE
from sim.network import NetworkConfig
from sim.scenario import Scenario
from wbc.control.settings import ControllerSettings
from wbc.link.udp import UdpLink
from wbc.runtime.master_station import MasterJob, MasterProcess, MasterRecord
from wbc.runtime.session import run_sim

TELEOP = [sys.executable, "-m", "wbc.cli"]
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _scenario(data: dict, **changes) -> Scenario:
    return dataclasses.replace(Scenario.from_dict(data), **changes)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def press_run(tmp_path_factory):
    """``teleop sim --fast`` of the press scenario through the command line (in this process,
    tests/_cli.py), once for the tests that read its outputs: what it left, and its output folder."""
    folder = tmp_path_factory.mktemp("press")
    scenario = folder / "press.json"
    scenario.write_text(json.dumps(PRESS))
    out = folder / "run"
    return run_teleop("sim", "--scenario", scenario, "--out", out, "--fast", "--quiet"), out


def test_teleop_sim_end_to_end(press_run):
    done, out = press_run
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    for name in ("metrics.json", "log.mcap", "tracking.png", "joints.png", "forces.png", "cycle_times.png"):
        assert (out / name).stat().st_size > 0, name
    assert metrics["cycles"] == 7600
    assert metrics["position_rms_mm"] < 2.0  # free motion, after each engagement's first 0.5 s
    assert metrics["orientation_rms_deg"] < 0.5
    assert metrics["max_engage_jump_mm"] < 0.01  # start-up and engagement: no jump
    assert metrics["joint_limit_violations"] == 0
    assert metrics["max_joint_speed_ratio"] <= 1.0
    assert metrics["max_joint_accel_ratio"] <= 1.0 + 1e-9
    assert metrics["max_torque_ratio"] <= 1.0 + 1e-9
    assert metrics["min_obstacle_distance_mm"] > 10.0  # keep-out: never within the IK's safety distance
    assert metrics["min_self_distance_mm"] > 5.0
    assert metrics["max_contact_force_n"] > 3.0  # the tool did press on the block
    assert metrics["contact_time_s"] > 0.3  # the block's last 6 mm are approached at the touch speed
    assert 0.05 < metrics["max_master_force_n"] <= MAX_FORCE + 1e-9  # felt, never beyond the Touch's peak
    assert metrics["force_reflection_rms_error_n"] < 0.6  # rate limit and thermal model bend impacts
    assert metrics["packets_received"] >= 7590 and metrics["packets_rejected"] == 0
    assert metrics["watchdog_trips"] == 0 and metrics["ik_fallbacks"] == 0


def test_replay_replots_a_log(teleop, press_run, tmp_path):
    done, out = press_run
    assert done.returncode == 0, done.stderr
    done = teleop("replay", out / "log.mcap", "--out", tmp_path / "again")
    assert done.returncode == 0, done.stderr
    assert f"replayed 7600 cycles from {out / 'log.mcap'}" in done.stdout
    for name in ("tracking", "joints", "forces", "cycle_times"):
        assert (tmp_path / "again" / f"{name}.png").stat().st_size > 0, name


@pytest.mark.slow
def test_master_and_slave_processes_over_loopback(tmp_path):
    scenario = tmp_path / "free.json"
    scenario.write_text(json.dumps(FREE))
    port = _free_port()
    out = tmp_path / "slave"
    slave = subprocess.Popen(
        [*TELEOP, "slave", "--listen", f"127.0.0.1:{port}", "--out", str(out), "--scenario", str(scenario)],
        env=ENV,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until_bound(port, slave)  # the slave has built its model and world, and listens
        master = subprocess.run(
            [
                *TELEOP,
                "master",
                "--device",
                "sim",
                "--to",
                f"127.0.0.1:{port}",
                "--scenario",
                str(scenario),
                "--duration",
                "2.0",
            ],
            env=ENV,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert master.returncode == 0, master.stderr
        time.sleep(0.3)  # the slave runs on past its watchdog's 50 ms without the master
        slave.send_signal(signal.SIGTERM)  # stops cleanly and writes its metrics
        slave.wait(timeout=30)
    finally:
        if slave.poll() is None:
            slave.kill()
    assert slave.returncode == 0
    metrics = json.loads((out / "metrics.json").read_text())
    sent = json.loads(master.stdout)["link"]["sent"]
    # The master streamed the whole 2 s (its rate on a loaded machine is the benchmark's business).
    assert sent > 500
    assert metrics["packets_received"] == sent + metrics["handshake_packets"]  # loopback loses nothing
    assert metrics["packets_rejected"] == 0
    assert metrics["engagements"] == 1
    assert metrics["watchdog_trips"] == 1  # the master went silent before the slave stopped


def test_watchdog_trips_and_the_arm_comes_to_rest(tmp_path):
    from robots.model import load_robot
    from sim.touch_sim import SimulatedTouch
    from sim.world import MujocoWorld
    from wbc.control.controller import Flag, TeleopController
    from wbc.runtime.master_station import MasterStation
    from wbc.runtime.slave_station import SlaveStation, controller_settings

    scenario = _scenario(FREE, obstacles=())
    robot = load_robot()
    settings = controller_settings(scenario)
    world = MujocoWorld((), control_dt=settings.dt)
    world.reset(np.array(scenario.robot.q0))
    controller = TeleopController(robot, settings)
    now = [0.0]
    slave_end = UdpLink.slave_end(clock=lambda: now[0])
    master_end = UdpLink.master_end(slave_end.address, clock=lambda: now[0])
    touch = SimulatedTouch(scenario.master.waypoints)
    master = MasterStation(touch, master_end, settings.dt, advance=touch.step)
    slave = SlaveStation(controller, world, slave_end, advance=world.step)
    cut, end = 1.25, 2.25  # the master goes silent mid-motion (the stylus is moving at 1.25 s)
    hold, dq, ddq_ref, dq_ref = [], [], [], []
    for k in range(int(end / settings.dt)):
        now[0] = k * settings.dt
        if now[0] < cut:
            master.tick(now[0])
        slave.tick(now[0])
        hold.append(controller.output.flags[Flag.HOLD])
        dq.append(world.state.dq.copy())
        dq_ref.append(controller.joint_reference.reference.dq.copy())
        ddq_ref.append(controller.joint_reference.reference.ddq.copy())
    # Fresh packets again, the clutch still held: the arm stays put until the clutch is re-pressed.
    resumed = []
    for k in range(int(end / settings.dt), int((end + 0.2) / settings.dt)):
        now[0] = k * settings.dt
        master.tick(now[0])
        slave.tick(now[0])
        flags = controller.output.flags
        resumed.append((flags[Flag.ENGAGED], flags[Flag.HOLD], touch.read().clutch))
    master_end.close()
    slave_end.close()
    resumed = np.array(resumed)
    assert resumed[:, 2].all()  # the operator holds the clutch throughout
    assert not resumed[-100:, 1].any()  # no longer holding: packets are fresh
    assert not resumed[:, 0].any()  # but not engaged: a held clutch does not resume motion
    hold, dq, dq_ref, ddq_ref = map(np.array, (hold, dq, dq_ref, ddq_ref))
    cut_index = int(cut / settings.dt)
    assert np.abs(dq[cut_index - 50]).max() > 0.05  # it was moving when the master went silent
    trip = np.flatnonzero(hold)[0]
    assert 0 < (trip - cut_index) * settings.dt <= 0.060
    assert controller.counters.watchdog_trips == 1
    limits = controller.limits
    assert np.all(np.abs(ddq_ref[trip:]) <= limits.acceleration + 1e-9)  # braked within limits
    assert np.all(np.abs(dq_ref[trip:]) <= limits.velocity + 1e-9)
    assert np.abs(dq_ref[-1]).max() < 1e-12  # the reference is at rest
    assert np.abs(dq[-1]).max() < 1e-3  # and so is the arm


def test_loss_and_jitter_keep_tracking_bounded():
    run = run_sim(
        _scenario(FREE, network=dataclasses.replace(Scenario().network, loss=0.2, jitter_ms=20.0)),
        fast=True,
        progress=False,
    )
    m = run.metrics
    assert m["packets_lost"] > 0.15 * m["cycles"]  # the impairment is real
    assert m["watchdog_trips"] == 0
    assert m["position_rms_mm"] < 5.0
    assert m["max_engage_jump_mm"] < 0.01
    assert m["joint_limit_violations"] == 0 and m["max_joint_speed_ratio"] <= 1.0
    assert np.all(np.isfinite(run.signals["tau"]))


def _contact_breaks(signals: dict[str, np.ndarray], start: float, stop: float) -> int:
    t = signals["t"][:, 0]
    window = (t >= start) & (t <= stop)
    touching = np.linalg.norm(signals["contact_force"][window], axis=1) > 0.5
    return int(np.count_nonzero(touching[1:] != touching[:-1]))


def test_passivity_under_a_50_ms_round_trip():
    """25 ms each way. The master renders the surface the slave touches itself, by rules that never push
    on the operator with energy nobody put in (retarget.local_surface), so its port stays passive even
    with the passivity controller off; on, the controller guards what still crosses the link (the
    friction a sliding tool feels). The press holds either way."""
    network = dataclasses.replace(Scenario().network, delay_ms=25.0)
    for passivity in (True, False):
        controller = {"passivity": passivity, "derivative_on_reference": False}
        run = run_sim(_scenario(PRESS, network=network, controller=controller), fast=True, progress=False)
        assert run.metrics["max_contact_force_n"] > 3.0
        assert run.metrics["max_master_force_n"] > 0.5  # the operator felt the surface
        assert run.signals["po_energy"][:, 0].min() >= -1e-6, passivity
        assert _contact_breaks(run.signals, 5.2, 5.75) == 0


@pytest.mark.slow
def test_paced_run_records_each_loop_iteration(tmp_path):
    """A paced run keeps every iteration's work time; an iteration is a deadline miss exactly when its
    work outlasted the period."""
    run = run_sim(_scenario(FREE, duration=0.4), None, fast=False, progress=False)
    loop = run.signals["loop_us"][:, 0]
    assert loop.shape == (400,) and np.all(loop > 0)
    assert run.metrics["deadline_misses"] == int(np.count_nonzero(loop > 1000.0))
    assert run.metrics["loop_max_us"] == pytest.approx(loop.max())
    assert run.metrics["loop_stalls"] == int(np.count_nonzero(loop > 2000.0))


@pytest.mark.slow
def test_paced_run_feels_the_press_through_the_master_process():
    """Paced, the simulated Touch runs in its own process: its rendered force comes back with the run,
    follows the contact force, and its counters reach the metrics. (How many of its cycles began late
    is the machine's business, not a bound here: ``teleop bench cycle`` reports it.)"""
    run = run_sim(_scenario(PRESS), None, fast=False, progress=False)
    metrics = run.metrics
    assert run.signals["master_force"].shape == (7600, 3)
    assert metrics["max_contact_force_n"] > 3.0
    assert 0.05 < metrics["max_master_force_n"] <= MAX_FORCE + 1e-9
    assert metrics["force_reflection_rms_error_n"] < 0.6
    assert metrics["packets_received"] >= 7500 and metrics["packets_rejected"] == 0
    assert metrics["watchdog_trips"] == 0
    late = metrics["master_late_cycles"]  # counted by the master's own loop, in its process
    assert isinstance(late, int) and 0 <= late <= 7600
    assert metrics["min_passivity_energy_j"] >= -1e-9  # its port stayed passive
    assert metrics["contact_breaks"] == 0
    assert metrics["steal_s"] is None or 0.0 <= metrics["steal_s"] <= 2 * metrics["wall_time_s"]


def test_master_record_is_sampled_and_held_at_the_slave_cycles():
    """The slave's cycle starting at s seconds sees the newest master cycle begun by then: ⌊s/dt⌋."""
    rows = np.arange(5.0)
    record = MasterRecord(1e-3, np.c_[rows, -rows, rows], 10 * rows, 0, 0)
    seen = record.at(np.array([-1e-4, 0.0, 0.00099, 0.0031, 0.5]))
    np.testing.assert_array_equal(seen["master_force"][:, 1], [0, 0, 0, -3, -4])
    np.testing.assert_array_equal(seen["po_energy"][:, 0], [0, 0, 0, 30, 40])


def test_a_master_process_that_fails_is_a_clear_error():
    """A job the simulated Touch refuses (no waypoints) ends the child; the parent raises its error."""
    job = MasterJob((), ("127.0.0.1", _free_port()), ControllerSettings(), NetworkConfig(), 0.05, 10)
    with pytest.raises(RuntimeError, match="(?s)the master process failed.*at least one waypoint"):
        MasterProcess(job)


def test_a_master_process_that_dies_mid_run_is_reported_at_once():
    """Killed after it started, the master process is reported by the next check, not at the end."""
    slave_end = UdpLink.slave_end()
    master = MasterProcess(MasterJob(tuple(_scenario(FREE).master.waypoints), slave_end.address,
                                     ControllerSettings(), NetworkConfig(), 0.05, 5000))  # fmt: skip
    try:
        master.start(time.monotonic())
        master.check()  # running: nothing to report
        master._process.kill()
        master._process.wait(timeout=5.0)
        with pytest.raises(RuntimeError, match="the master process ended"):
            master.check()
    finally:
        master.close()
        slave_end.close()
