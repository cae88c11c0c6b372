"""Attacks on the link's sessions, over real loopback sockets: replays from another session (both age
modes), forged timestamps and sequence numbers, another address, a restarted master, a restarted slave.

The attacker's reach is stated in each test. "Through the master's socket" stands for an attacker
who can forge the master's source address (loopback offers no unprivileged way to spoof it, so the
test sends from the master end's own socket).
"""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from _link import FakeClock, handshake, reseal

from robots.interfaces import BUTTON_CLUTCH, MasterSample
from wbc.link.endpoint import AgeCheck
from wbc.link.packets import Kind, PacketCodec, RejectReason, SlaveFeedback
from wbc.link.udp import UdpLink
from wbc.runtime.master_station import MasterStation

KEY = b"0123456789abcdef-shared-key"
MODES = [AgeCheck.SAME_HOST, AgeCheck.ECHO]


def sample(i: int, buttons: int = BUTTON_CLUTCH) -> MasterSample:
    s = MasterSample(buttons=buttons)
    s.position[:] = [1e-3 * i, 0.0, 0.05]
    return s


def drain(link, seconds: float = 0.02) -> list:
    """Poll ``link`` for ``seconds`` of real time; copies of every message poll returned."""
    got, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        msg = link.poll()
        if msg is not None:
            copy = type(msg)()
            copy.copy_from(msg)
            got.append(copy)
    return got


def exchange(master, slave, clock: FakeClock | None, cycles: int, start: int = 0) -> int:
    """``cycles`` of master → slave samples and slave → master feedback; returns samples accepted."""
    accepted = 0
    for i in range(start, start + cycles):
        if clock is not None:
            clock.t += 1e-3
        master.send(sample(i))
        accepted += len(drain(slave, 0.002))
        slave.send(SlaveFeedback())
        drain(master, 0.002)
    return accepted


@pytest.mark.parametrize("mode", MODES)
def test_a_recorded_session_replayed_into_a_fresh_slave_moves_nothing(mode, raw):
    """The issue's replay: every datagram of a keyed session (its HELLO included) recorded on the wire
    and replayed into a freshly started slave with the same key. Same host, the HELLO is refused as
    stale and the data packets belong to no session; judged by round trips, the HELLO earns a WELCOME to
    the replayer and nothing else, and every data packet carries another session's id."""
    clock = FakeClock()
    first = UdpLink.slave_end(key=KEY, clock=clock, age_check=mode)
    master = UdpLink.master_end(first.address, key=KEY, clock=clock, age_check=mode)
    tape: list[bytes] = []
    sniff = first._receive  # the recorder: a copy of every datagram the first slave received

    def recording():
        datagram = sniff()
        if datagram is not None:
            tape.append(bytes(datagram[0]))
        return datagram

    first._receive = recording
    with first, master:
        handshake(master, first)
        assert exchange(master, first, clock, 50) == 50
    fresh = UdpLink.slave_end(key=KEY, clock=clock, age_check=mode)
    with fresh:
        for data in tape:
            raw.sendto(data, fresh.address)
        got = drain(fresh, 0.1)
        c = fresh.counters
        assert got == [] and c.accepted == 0 and c.sessions == 0 and fresh.session is None
        assert c.received == len(tape) == 1 + 50
        if mode is AgeCheck.SAME_HOST:
            assert c.rejected[RejectReason.STALE] == 1 and c.rejected[RejectReason.SESSION] == 50
        else:
            assert c.handshake_packets == 1 and c.rejected[RejectReason.SESSION] == 50


@pytest.mark.parametrize("keyed", [True, False])
@pytest.mark.parametrize("mode", MODES)
def test_packets_of_another_session_are_refused_even_from_the_masters_address(mode, keyed):
    """A master's packets of its previous session, replayed through its socket into its new session:
    refused by the id, before any HMAC is computed; with the id rewritten to the new session's (it
    travels in clear), refused by the tag, which the session key makes different in every session."""
    key = KEY if keyed else None
    clock = FakeClock()
    slave = UdpLink.slave_end(key=key, clock=clock, age_check=mode)
    master = UdpLink.master_end(slave.address, key=key, clock=clock, age_check=mode)
    with slave, master:
        handshake(master, slave)
        exchange(master, slave, clock, 5)
        old = [bytes(master.encode(sample(900 + i))) for i in range(3)]  # never sent: fresh, but old id
        master.session = None  # the master re-handshakes: a new session between the same two ends
        clock.t += 0.6  # past the takeover time
        handshake(master, slave)
        assert exchange(master, slave, clock, 5, start=10) == 5 and slave.counters.sessions == 2
        accepted = slave.counters.accepted
        for data in old:
            master.send_bytes(data)
        assert drain(slave) == [] and slave.counters.rejected[RejectReason.SESSION] == 3
        relabelled = bytearray(old[0])
        struct.pack_into("<Q", relabelled, 8, slave.session.id)
        master.send_bytes(bytes(reseal(relabelled, key, sign=False)))
        got = drain(slave)
        if keyed:
            assert got == [] and slave.counters.rejected[RejectReason.AUTH] == 1
            assert slave.counters.accepted == accepted
        else:  # unkeyed the id is all there is (what the loopback-only rule is for): refused by its age
            assert got == [] and slave.counters.rejected[RejectReason.STALE] == 1


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    ("shift", "reason"),
    [(1e6, RejectReason.FUTURE), (1.0, RejectReason.FUTURE), (-1e6, RejectReason.STALE), (1e300, None)],
)
def test_forged_timestamps_are_refused_in_both_age_modes(mode, shift, reason):
    """Packets sealed with the session's own key (an attacker who holds the key, or a broken master)
    whose t_send is moved by ±1 s … 1e300 s: refused as from the future or stale, and the next honest
    packet is taken at once (nothing freezes)."""
    clock = FakeClock()
    slave = UdpLink.slave_end(key=KEY, clock=clock, age_check=mode)
    master = UdpLink.master_end(slave.address, key=KEY, clock=clock, age_check=mode)
    with slave, master:
        handshake(master, slave)
        exchange(master, slave, clock, 10)
        session = master.session
        codec = session.codecs[Kind.MASTER]
        for _ in range(3):
            t_hold = clock.t - session.peer_t_received
            forged = codec.encode(sample(50), session.tx_seq, clock.t + shift, session.peer_t_send, t_hold)
            session.tx_seq += 1
            master.send_bytes(forged)
        assert drain(slave) == []
        rejected = slave.counters.rejected
        if reason is not None:
            assert rejected[reason] == 3
        else:  # 1e300 s ahead: from the future in either mode
            assert rejected[RejectReason.FUTURE] == 3
        master.send(sample(60))
        got = drain(slave)
        assert len(got) == 1 and got[0].position[0] == pytest.approx(0.06)


def test_a_resent_hello_and_its_second_welcome_are_no_rejections():
    """A HELLO resent before its WELCOME arrived (a slow slave) is answered with the same WELCOME; the
    copies that land after the session opened are handshake packets at both ends, not rejections."""
    clock = FakeClock()
    slave = UdpLink.slave_end(key=KEY, clock=clock, max_age=0.2)
    master = UdpLink.master_end(slave.address, key=KEY, clock=clock, max_age=0.2)
    with slave, master:
        master.poll()  # HELLO
        clock.t += 0.06  # past the HELLO interval
        master.poll()  # no answer yet: HELLO again, the same nonce
        drain(slave)  # both answered, with the same WELCOME
        drain(master)
        assert master.session is not None
        assert exchange(master, slave, clock, 5) == 5
        assert slave.counters.handshake_packets == 2 and master.counters.handshake_packets == 2
        assert slave.counters.rejected_total == 0 and master.counters.rejected_total == 0
        assert slave.counters.sessions == 1 and master.counters.sessions == 1


def test_a_forged_sequence_number_from_another_address_never_reaches_the_slave(raw):
    """The issue's lock-out: without a key, one forged datagram with sequence 2·10⁹ from another host.
    The slave's socket is pinned to its master, so the kernel drops it; the master keeps control and
    the feedback keeps going to it."""
    slave = UdpLink.slave_end()
    master = UdpLink.master_end(slave.address)
    with slave, master:
        handshake(master, slave)
        assert exchange(master, slave, None, 5) == 5
        forged = PacketCodec(Kind.MASTER, session=slave.session.id).encode(
            sample(7), 2_000_000_000, time.monotonic()
        )
        raw.sendto(bytes(forged), slave.address)
        assert exchange(master, slave, None, 20, start=5) == 20
        assert slave.peer == master.address
        assert slave.counters.rejected_total == 0 and slave.counters.received == 1 + 25


def test_a_forged_sequence_number_through_the_masters_address_is_a_refused_jump():
    """The same forgery arriving with the master's address and the session's id (an on-path attacker on
    an unkeyed link): refused as a jump, and the master's next packets are still accepted."""
    slave = UdpLink.slave_end()
    master = UdpLink.master_end(slave.address)
    with slave, master:
        handshake(master, slave)
        exchange(master, slave, None, 5)
        forged = master.session.codecs[Kind.MASTER].encode(sample(7), 2_000_000_000, time.monotonic())
        master.send_bytes(forged)
        assert drain(slave) == [] and slave.counters.rejected[RejectReason.JUMP] == 1
        assert exchange(master, slave, None, 20, start=5) == 20
        assert slave.counters.rejected[RejectReason.OLD] == 0


def test_packets_from_another_address_are_refused_before_any_decoding(raw):
    """While a session is pending (the slave's socket not yet pinned), a packet from another address is
    refused by its address, whatever it holds."""
    slave = UdpLink.slave_end()
    master = UdpLink.master_end(slave.address)
    with slave, master:
        handshake(master, slave)
        good = bytes(master.encode(sample(1)))  # valid, of the pending session
        raw.sendto(good, slave.address)
        assert drain(slave) == [] and slave.counters.rejected[RejectReason.ADDRESS] == 1
        master.send_bytes(good)
        assert len(drain(slave)) == 1 and slave.peer == master.address


def test_a_live_session_cannot_be_taken_over_and_a_restarted_master_is_back_within_a_second():
    """Fake clock, 1 ms per cycle. While master A streams, a second master B gets no session (the
    slave, pinned to A, never even sees B's HELLOs). A stops (its process died): B's session opens
    once the slave has heard nothing from A for its takeover time, and no later than B's next HELLO
    after that (endpoint.py: back within ``takeover_after_s`` + ``hello_interval_s``)."""
    clock = FakeClock()
    slave = UdpLink.slave_end(key=KEY, clock=clock)
    a = UdpLink.master_end(slave.address, key=KEY, clock=clock)
    b = UdpLink.master_end(slave.address, key=KEY, clock=clock)
    with slave, a, b:
        handshake(a, slave)
        for k in range(500):  # 0.5 s
            clock.t += 1e-3
            a.send(sample(k))
            b.poll()  # B says HELLO every 50 ms
            slave.poll()
            slave.send(SlaveFeedback())
            a.poll()
        assert b.session is None and slave.session.peer == a.address
        a_last = clock.t
        a.close()
        while not (slave.session is not None and slave.session.peer == b.address):
            # B keeps trying; the slave keeps serving the session of the dead A
            assert clock.t - a_last < 1.0, "the restarted master was not accepted within 1 s"
            clock.t += 1e-3
            b.poll()
            b.send(sample(0))
            slave.poll()
            slave.send(SlaveFeedback())
        back = clock.t - a_last
        assert slave.takeover_after_s < back <= slave.takeover_after_s + b.hello_interval_s + 2e-3, back
        assert slave.counters.sessions == 2


def test_a_session_just_welcomed_cannot_be_taken_before_its_first_packet_arrives():
    """Fake clock, no sleeps: master A is welcomed and streams, but its first packet is still on the
    way when master B (with the key, from another address) says HELLO. B is welcomed too (a pending
    session holds nothing: tests/test_attacks.py), but A's packet, first, confirms A's session, and B's
    packets are refused. Once a pending session has expired, a new master is welcome."""
    clock = FakeClock()
    slave = UdpLink.slave_end(key=KEY, clock=clock, max_age=0.2)
    a = UdpLink.master_end(slave.address, key=KEY, clock=clock, max_age=0.2)
    b = UdpLink.master_end(slave.address, key=KEY, clock=clock, max_age=0.2)
    with slave, a, b:
        a.poll()  # HELLO
        drain(slave)  # WELCOME: A's session is pending at the slave
        drain(a)
        assert a.session is not None and slave.pending is not None
        b.poll()  # B's HELLO arrives before A's first packet
        drain(slave)
        drain(b)
        assert exchange(a, slave, clock, 3) == 3 and slave.session.peer == a.address
        b.send(sample(9))
        assert drain(slave) == [] and slave.session.peer == a.address  # B's packets never land

    slave = UdpLink.slave_end(key=KEY, clock=clock, max_age=0.2)
    a = UdpLink.master_end(slave.address, key=KEY, clock=clock, max_age=0.2)
    b = UdpLink.master_end(slave.address, key=KEY, clock=clock, max_age=0.2)
    with slave, a, b:
        a.poll()
        drain(slave)  # pending for A, which then dies before its first packet
        a.close()
        clock.t += 1.01  # past PENDING_S
        b.poll()
        drain(slave)
        drain(b)
        assert b.session is not None


class _Stylus:
    """A master device whose buttons the test sets (the clutch held or not); positions are fixed."""

    def __init__(self) -> None:
        self.buttons = BUTTON_CLUTCH

    def read(self) -> MasterSample:
        return sample(0, self.buttons)

    def write_force(self, force: np.ndarray) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_restarted_slave_makes_the_master_handshake_again_and_the_operator_re_clutch():
    """The slave process is replaced by a new one on the same port. The master, hearing nothing for
    its re-handshake time, opens a session with the new slave; the clutch, held through the outage,
    is withheld from the new slave until the operator lets go of it and presses again."""
    clock = FakeClock()
    slave = UdpLink.slave_end(clock=clock)
    port = slave.address[1]
    end = UdpLink.master_end(slave.address, clock=clock, rehandshake_after_s=0.3)
    stylus = _Stylus()
    station = MasterStation(stylus, end, 1e-3)

    def run(link, cycles: int) -> list[int]:
        buttons = []
        for _ in range(cycles):
            clock.t += 1e-3
            station.tick(clock.t)
            for msg in drain(link, 0.001):
                buttons.append(msg.buttons)
            link.send(SlaveFeedback())
        return buttons

    with end:
        handshake(end, slave)
        assert all(b & BUTTON_CLUTCH for b in run(slave, 20))
        slave.close()
        fresh = UdpLink.slave_end(port=port, clock=clock)  # the restarted slave, same address
        with fresh:
            seen = run(fresh, 400)  # 0.4 s: the master re-handshakes after 0.3 s of silence
            assert end.counters.sessions == 2 and fresh.counters.sessions == 1
            assert seen and not any(b & BUTTON_CLUTCH for b in seen)  # withheld while still held
            stylus.buttons = 0
            assert run(fresh, 5) == [0] * 5
            stylus.buttons = BUTTON_CLUTCH
            assert all(b & BUTTON_CLUTCH for b in run(fresh, 5))
            assert station.clutch_withheld == len(seen)
        assert math.isfinite(end.rtt)
