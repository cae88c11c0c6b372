"""Attacks on the link's sessions and its command line (issue 19, part 3), each beside the control run
that shows the session working: a captured HELLO replayed to hold the slave, a flood after a master's
stall, an unkeyed Zenoh session joined by a local peer.

Fake clocks drive the link ends (no wall-clock figures); the datagrams travel over real loopback
sockets. "Another address" is a socket of the test's own, as any local process has.
"""

from __future__ import annotations

import os
import socket
import time

import pytest
from _link import FakeClock, handshake

from robots.interfaces import BUTTON_CLUTCH, MasterSample
from wbc.cli import main
from wbc.link import keys
from wbc.link.endpoint import AgeCheck
from wbc.link.packets import RejectReason, SlaveFeedback
from wbc.link.udp import UdpLink

KEY = b"0123456789abcdef-shared-key"


def sample(i: int) -> MasterSample:
    s = MasterSample(buttons=BUTTON_CLUTCH)
    s.position[:] = [1e-3 * i, 0.0, 0.05]
    return s


def poll_until(end, condition, polls: int = 10_000) -> None:
    """Poll ``end`` until ``condition()`` holds (loopback delivers within the sender's call; the bound
    only stops a broken test)."""
    for _ in range(polls):
        end.poll()
        if condition():
            return
    raise AssertionError("the condition never held")


def exchange(master, slave, clock: FakeClock, cycles: int, start: int = 0) -> None:
    """``cycles`` of master samples, each polled in by the slave, and the slave's feedback back."""
    for i in range(start, start + cycles):
        clock.t += 1e-3
        accepted = slave.counters.accepted
        master.send(sample(i))
        poll_until(slave, lambda accepted=accepted: slave.counters.accepted > accepted)
        slave.send(SlaveFeedback())
        master.poll()


def flood_then_mark(raw, master, slave, junk: int) -> None:
    """``junk`` datagrams from another address, then one valid master packet; returns when the slave
    has taken the master's packet, i.e. after whatever of the junk reached it."""
    for _ in range(junk):
        raw.sendto(b"\x00" * 64, slave.address)
    accepted = slave.counters.accepted
    master.send(sample(10_000))
    poll_until(slave, lambda: slave.counters.accepted > accepted)


@pytest.mark.parametrize("mode", [AgeCheck.SAME_HOST, AgeCheck.ECHO])
def test_after_a_master_stall_the_kernel_filter_comes_back_with_the_session(mode, raw):
    """Row 2: the master stalls past the takeover time (the slave unpins, so a new master could say
    HELLO), then resumes in the same session. Its first packet pins the socket again: a flood from
    another address reaches the loop as little as before the stall (the control), where the old
    link let all 100 000 datagrams through."""
    clock = FakeClock()
    slave = UdpLink.slave_end(key=KEY, clock=clock, age_check=mode)
    master = UdpLink.master_end(slave.address, key=KEY, clock=clock, age_check=mode)
    with slave, master:
        handshake(master, slave)
        exchange(master, slave, clock, 5)
        flood_then_mark(raw, master, slave, 200)  # control: pinned, the kernel drops it all
        assert slave.counters.rejected[RejectReason.ADDRESS] == 0
        clock.t += 0.8  # the master stalls for 0.8 s
        slave.poll()  # the slave notices the silence and unpins
        assert not slave.session.pinned
        exchange(master, slave, clock, 5, start=10)  # the master resumes
        assert slave.session.pinned and slave.counters.sessions == 1
        received = slave.counters.received
        flood_then_mark(raw, master, slave, 200)
        assert slave.counters.received == received + 1  # the master's packet alone
        assert slave.counters.rejected[RejectReason.ADDRESS] == 0


@pytest.fixture
def no_key(monkeypatch):
    monkeypatch.delenv(keys.KEY_ENV, raising=False)


@pytest.mark.parametrize(
    "argv",
    [
        ["slave", "--link", "zenoh", "--duration", "0.1"],
        ["master", "--link", "zenoh", "--duration", "0.1", "--feedback-timeout", "0.1"],
    ],
)
def test_an_unkeyed_zenoh_link_is_refused_even_on_loopback(no_key, capsys, argv):
    """Any local process can join a Zenoh session and read the session id from it (row 3: a peer on
    ``wbc-teleop/**`` forged packets, locked the master out and moved the tool): without a key it is
    refused in one line before anything opens, unless --insecure."""
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == [
        "teleop: error: --link zenoh without a key: any process that reaches a Zenoh endpoint, on "
        "loopback any local one, can join the session and drive the arm; give a key (--key-file or "
        "$WBC_TELEOP_KEY), or say --insecure"
    ]


def test_insecure_lets_an_unkeyed_zenoh_link_through_with_a_warning_and_a_key_needs_nothing():
    assert keys.check_zenoh_key(KEY, insecure=False) is None
    warning = keys.check_zenoh_key(None, insecure=True)
    assert warning == (
        "teleop: warning: --link zenoh without a key (--insecure): any local process can join the session"
    )
    assert os.linesep not in warning


def captured_hello(clock: FakeClock, mode: AgeCheck) -> bytes:
    """A keyed master's HELLO as an attacker records it on the wire (sent to a socket of the test's,
    so the slave under attack never saw it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as wire:
        wire.bind(("127.0.0.1", 0))
        with UdpLink.master_end(wire.getsockname(), key=KEY, clock=clock, age_check=mode) as victim:
            victim.poll()  # its first poll says HELLO
        return wire.recvfrom(2048)[0]


def run_under_replay(master, slave, replay, clock: FakeClock, cycles: int, every: int = 5) -> None:
    """``cycles`` control periods of 1 ms: the replayed HELLO every ``every`` of them (sent first, so
    it is ahead of the master's in the slave's socket), the master's and the slave's polls and sends."""
    for k in range(cycles):
        clock.t += 1e-3
        if k % every == 0:
            replay()
        if master is not None:
            master.poll()
            if master.session is not None:
                master.send(sample(k))
        slave.poll()
        if slave.session is not None:
            slave.send(SlaveFeedback())


@pytest.mark.parametrize("replayed", [False, True], ids=["control", "replayed"])
def test_a_replayed_hello_holds_no_session_and_the_slave_says_what_it_refused(raw, replayed):
    """Row 1, over UDP with --remote (ECHO: a HELLO's age cannot be judged): one captured HELLO replayed
    every 5 ms from another address. As in the control run without it, the real master gets in at
    once, and, stopped and restarted after the takeover time, again; the replay is refused once its
    pending session has expired, and the slave says so in one line."""
    from wbc.runtime.refusals import HelloRefusals

    mode = AgeCheck.ECHO
    clock = FakeClock()
    hello = captured_hello(clock, mode)
    lines: list[str] = []
    with UdpLink.slave_end(key=KEY, clock=clock, age_check=mode) as slave:
        refusals = HelloRefusals(slave, lines.append)

        def replay() -> None:
            if replayed:
                raw.sendto(hello, slave.address)
            refusals.check(clock.t)

        with UdpLink.master_end(slave.address, key=KEY, clock=clock, age_check=mode) as master:
            run_under_replay(None, slave, replay, clock, 50)  # the replay runs before the master starts
            run_under_replay(master, slave, replay, clock, 100)
            assert slave.session is not None and slave.session.peer == master.address
            accepted = slave.counters.accepted
            assert accepted >= 90  # it streams: within ten periods of its first HELLO
        run_under_replay(None, slave, replay, clock, 1500)  # the master is gone; the replay goes on
        with UdpLink.master_end(slave.address, key=KEY, clock=clock, age_check=mode) as restarted:
            run_under_replay(restarted, slave, replay, clock, 100)
            assert slave.session.peer == restarted.address and slave.counters.sessions == 2
            assert slave.counters.accepted - accepted >= 90
    if not replayed:
        assert lines == [] and slave.counters.hellos_refused == 0
        return
    assert slave.counters.rejected[RejectReason.REPLAY] > 0
    assert lines and all("\n" not in line for line in lines)
    assert lines[0].startswith("teleop: refused ") and f"from 127.0.0.1:{raw.getsockname()[1]}" in lines[0]
    assert lines[0].endswith("a replay of a HELLO this slave answered before (recorded and sent again)")


def test_a_replayed_hello_holds_no_session_over_zenoh():
    """Row 1 over Zenoh, where no address tells masters apart: a local peer publishes one captured
    HELLO on the master's topic every 5 ms. The real master gets in, and so does a restarted one once
    the first has been silent for the takeover time; the replay is refused (``busy`` while a session
    is live, ``replay`` after)."""
    zenoh = pytest.importorskip("zenoh")
    from wbc.link.zenoh_link import ZenohLink, zenoh_config

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{probe.getsockname()[1]}"
    prefix, mode, clock = "wbc-teleop/replay", AgeCheck.ECHO, FakeClock()
    hello = captured_hello(clock, mode)
    options = {"key": KEY, "clock": clock, "age_check": mode, "prefix": prefix}
    with (
        ZenohLink.slave_end(listen=[endpoint], **options) as slave,
        zenoh.open(zenoh_config(connect=[endpoint])) as attacker,
    ):
        publisher = attacker.declare_publisher(f"{prefix}/master")

        def serve(master, until, cycles: int = 3000) -> None:
            for k in range(cycles):  # 1 ms of the fake clock per iteration
                clock.t += 1e-3
                if k % 5 == 0:
                    publisher.put(hello)
                run_under_replay(master, slave, lambda: None, clock, 1)
                if until():
                    return
                time.sleep(2e-4)  # let Zenoh's threads deliver
            assert master is None, "the master never got in"

        serve(None, lambda: False, cycles=100)  # the replay runs before the master starts
        with ZenohLink.master_end(connect=[endpoint], **options) as master:
            serve(master, lambda: slave.counters.accepted >= 20)
        clock.t += 0.6  # the master is gone for longer than the takeover time
        with ZenohLink.master_end(connect=[endpoint], **options) as restarted:
            accepted = slave.counters.accepted
            serve(restarted, lambda: slave.counters.accepted >= accepted + 20)
        assert slave.counters.sessions == 2
        assert slave.counters.rejected[RejectReason.BUSY] + slave.counters.rejected[RejectReason.REPLAY] > 0
