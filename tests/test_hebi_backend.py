"""HebiBackend against hebi-py's own hardware-free pieces.

The group used here is ``hebi.util.create_imitation_group(6)``: hebi-py's **imitation group, not
hardware**. It runs libhebi's real message plumbing (GroupCommand/GroupFeedback, gains parsing,
acknowledged sends) and its feedback simply echoes the last command (no dynamics). The lookup test
uses a real ``hebi.Lookup()`` on this machine, where no modules are on the network.
"""

from __future__ import annotations

import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

hebi = pytest.importorskip("hebi")

from robots.a2085 import JOINT_NAMES  # noqa: E402
from robots.devices.hebi import (  # noqa: E402
    GAINS_FILE,
    HebiBackend,
    HebiFeedbackLostError,
    HebiGainsError,
    HebiUnavailableError,
    import_hebi,
)
from robots.interfaces import ArmCommand, Backend  # noqa: E402

# Velocity and effort travel as float32 in HEBI messages.
F32 = 1e-6


def imitation_group(size: int = 6):
    """hebi-py's imitation group, handed out once its feedback thread has delivered a first frame.

    libhebi 2.24 can deadlock releasing a group whose thread has not run yet (hebiGroupRelease joins
    a thread that waits forever): measured here, releasing right after creation hung within 300
    tries, and never in 300 once the first feedback had arrived."""
    group = hebi.util.create_imitation_group(size)
    if group.get_next_feedback(timeout_ms=1000) is None:
        raise RuntimeError("the imitation group sent no feedback within 1 s")
    return group


@pytest.fixture
def backend():
    b = HebiBackend(imitation_group(), feedback_hz=500.0, command_lifetime_ms=80)
    yield b
    b.close()


def _command(q, dq, tau) -> ArmCommand:
    return ArmCommand(tau=np.asarray(tau, float), q=np.asarray(q, float), dq=np.asarray(dq, float))


def test_is_a_backend_and_configures_the_group(backend):
    assert isinstance(backend, Backend)
    assert backend.dt == pytest.approx(1.0 / 500.0)
    assert backend.group.feedback_frequency == pytest.approx(500.0)
    assert backend.group.command_lifetime == 80


def test_written_command_comes_back_as_feedback(backend):
    q = [0.1, 1.2, 1.8, 2.2, -1.57, 0.3]
    dq = [0.0, -0.5, 0.25, 1.0, -2.0, 3.0]
    tau = [0.0, 6.46, -4.05, 0.647, -0.0437, 0.0]
    backend.write(_command(q, dq, tau))
    state = backend.read()
    np.testing.assert_allclose(state.q, q, atol=F32)
    np.testing.assert_allclose(state.dq, dq, atol=F32)
    np.testing.assert_allclose(state.tau, tau, atol=F32)
    assert np.all(np.isnan(state.wrench)), "X-series modules have no wrist F/T sensor"
    assert backend.counters.feedback == 1 and backend.counters.send_failures == 0


def test_read_refills_one_state_and_stamps_it_with_the_clock():
    ticks = iter([10.0, 10.5, 11.0])
    b = HebiBackend(imitation_group(), clock=lambda: next(ticks))
    first = b.read()
    assert first.t == 10.5
    b.write(_command(np.ones(6), np.zeros(6), np.zeros(6)))
    second = b.read()
    assert second is first and second.t == 11.0
    np.testing.assert_allclose(second.q, np.ones(6), atol=F32)


def test_nan_means_no_setpoint_and_is_sent_as_such(backend):
    q = np.array([0.1, np.nan, 0.3, np.nan, 0.5, 0.6])
    dq = np.full(6, np.nan)
    tau = np.array([np.nan, 2.0, np.nan, 0.5, np.nan, 0.1])
    backend.write(ArmCommand(tau=tau, q=q, dq=dq))
    fbk = backend.group.get_next_feedback(reuse_fbk=hebi.GroupFeedback(6))
    np.testing.assert_array_equal(np.isnan(fbk.position_command), np.isnan(q))
    np.testing.assert_array_equal(np.isnan(fbk.velocity_command), np.isnan(dq))
    np.testing.assert_array_equal(np.isnan(fbk.effort_command), np.isnan(tau))
    finite = ~np.isnan(q)
    np.testing.assert_allclose(fbk.position_command[finite], q[finite], atol=F32)
    finite = ~np.isnan(tau)
    np.testing.assert_allclose(fbk.effort_command[finite], tau[finite], atol=F32)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("q", np.zeros(5), r"ArmCommand\.q must be an array of shape \(6,\)"),
        ("dq", [0.0] * 6, r"ArmCommand\.dq must be an array of shape \(6,\)"),
        ("tau", np.array([0, 0, np.inf, 0, 0, 0.0]), r"ArmCommand\.tau must be finite or NaN"),
    ],
)
def test_bad_command_is_rejected_and_nothing_is_sent(backend, field, value, match):
    good = _command(np.full(6, 0.25), np.zeros(6), np.full(6, 0.5))
    backend.write(good)
    bad = _command(np.zeros(6), np.zeros(6), np.zeros(6))
    setattr(bad, field, value)
    with pytest.raises(ValueError, match=match):
        backend.write(bad)
    state = backend.read()
    np.testing.assert_allclose(state.q, 0.25, atol=F32)
    np.testing.assert_allclose(state.tau, 0.5, atol=F32)


class _DropoutGroup:
    """Fault injection around the real imitation group: ``get_next_feedback`` answers None
    (what hebi-py returns on a timeout) while ``silent`` is True, and for the next ``silent_polls``
    polls (counted down)."""

    def __init__(self) -> None:
        self.inner = imitation_group()
        self.silent = False
        self.silent_polls = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __setattr__(self, name, value):
        if name in ("inner", "silent", "silent_polls"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)

    def get_next_feedback(self, timeout_ms=None, reuse_fbk=None):
        assert timeout_ms == 0, "the backend must never block waiting for feedback"
        if self.silent_polls > 0:
            self.silent_polls -= 1
            return None
        return None if self.silent else self.inner.get_next_feedback(timeout_ms, reuse_fbk)


def test_missing_feedback_holds_the_state_counts_it_then_fails_after_the_timeout():
    now = [0.0]
    group = _DropoutGroup()
    b = HebiBackend(group, feedback_timeout_s=0.1, clock=lambda: now[0])
    b.write(_command(np.full(6, 0.7), np.zeros(6), np.zeros(6)))
    state = b.read()
    group.silent = True
    for k in range(1, 11):  # 10 ms steps up to exactly the timeout: stale but still served
        now[0] = 0.01 * k
        again = b.read()
        assert again is state and again.t == 0.0
        np.testing.assert_allclose(again.q, 0.7, atol=F32)
    assert b.counters.stale_reads == 10
    now[0] = 0.1001
    with pytest.raises(HebiFeedbackLostError, match=r"no feedback from the HEBI group for 0\.100 s"):
        b.read()
    group.silent = False
    assert b.read().t == pytest.approx(0.1001)  # feedback back: fresh again


def test_the_first_read_waits_for_a_measurement_and_never_serves_the_unmeasured_zeros():
    """Before the group's first feedback the state holds zeros, not the arm: seeding a controller with
    them would command the arm to jump to q = 0. The first read waits for a measurement instead."""
    group = _DropoutGroup()
    b = HebiBackend(group, feedback_timeout_s=1.0)
    b.write(_command(np.full(6, 0.7), np.zeros(6), np.zeros(6)))
    for _ in range(100):  # until the imitated arm reports 0.7 (behind the backend's back)
        echo = group.inner.get_next_feedback(timeout_ms=100)
        if echo is not None and np.allclose(echo.position, 0.7, atol=F32):
            break
    else:
        raise AssertionError("the imitation group never echoed the command")
    group.silent_polls = 5  # the backend's first five polls find no feedback yet
    state = b.read()
    assert group.silent_polls == 0  # it polled through the silence instead of serving the zeros
    np.testing.assert_allclose(state.q, 0.7, atol=F32)
    assert b.counters.feedback == 1 and b.counters.stale_reads == 0
    b.close()


def test_a_group_that_never_answers_fails_the_first_read_in_one_line():
    group = _DropoutGroup()
    b = HebiBackend(group, feedback_timeout_s=0.1)
    group.silent = True
    with pytest.raises(
        HebiFeedbackLostError, match=r"no feedback from the HEBI group yet, 0\.1 s after"
    ) as lost:
        b.read()
    assert "\n" not in str(lost.value)
    group.silent = False
    b.close()


def test_lookup_without_modules_names_family_names_and_waits(monkeypatch):
    """A real ``hebi.Lookup``: discovery runs for the wait asked (slept once, before the group is
    asked for), then the group is asked for by family and names with the timeout asked."""
    events = []
    real_sleep, real_lookup = time.sleep, hebi.Lookup

    class Lookup:
        def __init__(self):
            self.inner = real_lookup()
            events.append(("lookup",))

        def get_group_from_names(self, families, names, timeout_ms):
            events.append(("group", list(families), list(names), timeout_ms))
            return self.inner.get_group_from_names(families, names, timeout_ms=timeout_ms)

        @property
        def entrylist(self):
            return self.inner.entrylist

    def sleep(seconds):
        events.append(("sleep", seconds))
        real_sleep(seconds)

    monkeypatch.setattr(hebi, "Lookup", Lookup)
    monkeypatch.setattr(time, "sleep", sleep)
    with pytest.raises(HebiUnavailableError) as info:
        HebiBackend.connect(family="Arm", lookup_wait_s=0.2, timeout_ms=200)
    monkeypatch.undo()
    message = str(info.value)
    for needle in ("'Arm'", "J1_base", "J6_wrist3", "0.2 s", "200 ms", "Modules visible: none"):
        assert needle in message
    assert events == [("lookup",), ("sleep", 0.2), ("group", ["Arm"], list(JOINT_NAMES), 200)]


def _xml_gains(path):
    """Every field of a HEBI gains XML file as {hebi GroupCommand attribute: values}, parsed here
    independently of libhebi."""
    root = ET.parse(path).getroot()
    fields = {"control_strategy": root.find("control_strategy").text.split()}
    for loop in ("position", "velocity", "effort"):
        for element in root.find(loop):
            fields[f"{loop}_{element.tag}"] = element.text.split()
    return fields


def test_kit_gains_file_is_parsed_by_libhebi_and_acknowledged(backend):
    gains = backend.load_gains(GAINS_FILE, timeout_ms=200)
    fields = _xml_gains(GAINS_FILE)
    assert len(fields) == 1 + 3 * 14
    for attribute, text in fields.items():
        parsed = np.asarray(getattr(gains, attribute), dtype=float)
        np.testing.assert_allclose(parsed, [float(v) for v in text], rtol=1e-6, err_msg=attribute)
    # the numbers of the reference sheet (hebi.md §1b)
    np.testing.assert_array_equal(gains.control_strategy, [4] * 6)
    np.testing.assert_allclose(gains.position_kp, [50, 75, 30, 10, 5, 5])
    np.testing.assert_allclose(gains.position_max_output, [25, 40, 25, 5, 5, 5])
    np.testing.assert_allclose(gains.velocity_max_target, [3.4, 1.8, 3.4, 9.6, 9.6, 9.6], rtol=1e-6)
    np.testing.assert_allclose(gains.effort_kp, [0.1, 0.1, 0.1, 0.25, 0.25, 0.25], rtol=1e-6)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("this is not xml", "libhebi rejected gains file"),
        ("<group_gains><position><kp>1 2 3</kp></position></group_gains>", "libhebi rejected gains file"),
        ("<other_root><position><kp>1</kp></position></other_root>", "sets no position/velocity/effort"),
    ],
)
def test_bad_gains_files_are_rejected(backend, tmp_path, content, match):
    path = tmp_path / "gains.xml"
    path.write_text(content)
    with pytest.raises(HebiGainsError, match=match):
        backend.load_gains(path)


def test_missing_gains_file(backend, tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.xml does not exist"):
        backend.load_gains(tmp_path / "nothere.xml")


def test_close_stops_streaming(backend):
    backend.close()
    assert backend.group.feedback_frequency == 0.0
    with pytest.raises(RuntimeError, match="closed"):
        backend.write(ArmCommand())
    backend.close()  # idempotent


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"feedback_hz": 0.0}, "feedback_hz"),
        ({"feedback_timeout_s": -1.0}, "feedback_timeout_s"),
        ({"command_lifetime_ms": -5}, "command_lifetime_ms"),
    ],
)
def test_constructor_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HebiBackend(imitation_group(), **kwargs)


def test_missing_hebi_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "hebi", None)  # makes `import hebi` raise ImportError
    with pytest.raises(ImportError, match=r"pip install wbc-teleop\[hebi\]"):
        import_hebi()


def test_a_gripper_module_is_driven_like_hebi_arms_gripper_and_lapses_with_the_arm():
    """The command's gripper entry g becomes the gripper module's effort g·close + (1 − g)·open (as
    ``hebi.arm.Gripper``), clamped to [0, 1]; a NaN entry (a park's command) keeps the last one going
    out, and its group takes the arm's command lifetime (the imitation group echoes each command as its
    feedback)."""
    spool = imitation_group(1)
    backend = HebiBackend(
        imitation_group(),
        feedback_hz=500.0,
        command_lifetime_ms=80,
        gripper_group=spool,
        gripper_efforts=(-5.0, 1.0),
    )
    try:
        assert spool.command_lifetime == 80
        command = _command(np.zeros(6), np.zeros(6), np.zeros(6))

        def effort_after(g: float) -> float:
            command.gripper[0] = g
            backend.write(command)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                feedback = spool.get_next_feedback(timeout_ms=100)
                if feedback is not None and not np.isnan(feedback.effort[0]):
                    return float(feedback.effort[0])
            raise AssertionError("the gripper module reported no effort")

        assert effort_after(1.0) == pytest.approx(-5.0, abs=F32)
        assert effort_after(0.25) == pytest.approx(0.25 * -5.0 + 0.75 * 1.0, abs=F32)
        assert effort_after(7.0) == pytest.approx(-5.0, abs=F32)  # clamped: never past closed
        assert effort_after(-1.0) == pytest.approx(1.0, abs=F32)
        sends = []
        send = backend.gripper.send
        backend.gripper.send = lambda: sends.append(backend.gripper.state) or send()
        command.gripper[0] = np.nan
        for _ in range(3):  # NaN (a park's command): the last gripper command goes out with each
            backend.write(command)
        assert sends == [0.0, 0.0, 0.0]
        assert np.isnan(backend.read().gripper[0])  # its opening is not measured
    finally:
        backend.close()


def test_an_arm_config_with_a_gripper_drives_the_gripper_arm(tmp_path):
    """``hebi.gripper`` names the gripper module: the arm becomes the A-2085-06G, and its efforts reach
    ``HebiBackend.connect``; a bad effort is one line naming the field."""
    from robots.errors import ConfigurationError
    from wbc.runtime.arm_config import load_arm_config

    path = tmp_path / "cell.json"
    path.write_text('{"hebi": {"gripper": "gripperSpool", "gripper_close_effort": -3.0}}')
    config = load_arm_config(path)
    assert config.robot_model == "a2085_gripper" and load_arm_config().robot_model == "a2085"
    options = config.connect_options()
    assert (options["gripper"], options["gripper_close_effort"], options["gripper_open_effort"]) == (
        "gripperSpool",
        -3.0,
        1.0,
    )
    path.write_text('{"hebi": {"gripper": "gripperSpool", "gripper_open_effort": "wide"}}')
    with pytest.raises(ConfigurationError, match="hebi.gripper_open_effort"):
        load_arm_config(path)
