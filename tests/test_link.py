"""The UDP link over real loopback sockets, network impairments on it, and the watchdog.

Every datagram a test sends is accounted for: the receiver's counters must equal what an
independent model of the receiver predicts, reason by reason.
"""

from __future__ import annotations

import json
import math
import statistics
import struct
import time
import zlib

import pytest
from _link import FakeClock, delivered, handshake, reseal
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.interfaces import MasterSample
from sim.network import ImpairedLink, NetworkConfig
from wbc.control.watchdog import Watchdog
from wbc.link.packets import (
    MAGIC,
    PROTOCOL_VERSION,
    Kind,
    RejectReason,
    SlaveFeedback,
    Status,
    packet_size,
)
from wbc.link.udp import AgeCheck, LinkProtocol, UdpLink, sequence_delta

KEY = b"0123456789abcdef-shared-key"
OTHER_KEY = b"fedcba9876543210-other-key!"
M = 2**32


def sample(i: int) -> MasterSample:
    """A distinct, valid master sample for index i."""
    s = MasterSample(buttons=i % 4)
    s.position[:] = [1e-3 * i, -2e-3 * i, 0.05]
    c, n = math.cos(0.01 * i), math.sin(0.01 * i)
    s.rotation[:] = [[c, -n, 0.0], [n, c, 0.0], [0.0, 0.0, 1.0]]
    return s


def poll_until(link, received: int, timeout: float = 2.0) -> list:
    """Poll until ``link`` has received ``received`` datagrams; return copies of what poll returned."""
    got = []
    deadline = time.monotonic() + timeout
    while True:
        msg = link.poll()
        if msg is not None:
            copy = type(msg)()
            copy.copy_from(msg)
            got.append(copy)
        if link.counters.received >= received:
            return got
        assert time.monotonic() < deadline, f"only {link.counters.received} of {received} datagrams arrived"


def expected_reason(data: bytes, size: int, key: bytes | None, session: int | None = None) -> RejectReason:
    """Why a datagram that is not a valid MASTER packet of ``size`` bytes must be rejected by a slave in
    session ``session``: its id is read before anything else but the size of a header (a HELLO has its
    own codec), and a datagram whose kind byte names HELLO or CONTROL is judged by that kind's size."""
    if len(data) < 40:
        return RejectReason.SIZE
    if session is not None and data[3] != Kind.HELLO and struct.unpack_from("<Q", data, 8)[0] != session:
        return RejectReason.SESSION
    if data[3] in (Kind.HELLO, Kind.CONTROL):
        size = packet_size(Kind(data[3]), key is not None)
    magic, version, kind = struct.unpack_from("<HBB", data)
    if magic != MAGIC:
        return RejectReason.MAGIC
    if version != PROTOCOL_VERSION:
        return RejectReason.VERSION
    if kind not in (Kind.MASTER, Kind.HELLO, Kind.CONTROL):
        return RejectReason.KIND
    if len(data) != size:
        tag_mismatch = len(data) == (size - 16 if key else size + 16)
        return RejectReason.AUTH if tag_mismatch else RejectReason.SIZE
    crc_offset = size - 4 - (16 if key else 0)
    assert struct.unpack_from("<I", data, crc_offset)[0] != zlib.crc32(data[:crc_offset])
    return RejectReason.CHECKSUM


# ---------------------------------------------------------------- receive loop under arbitrary input

NOW = 100.0
MAX_AGE = 0.05
BASE = M - 6  # the unwrapped sequence numbers cross 2³² during a run
AGES = {"valid": 0.001, "stale": 2 * MAX_AGE, "future": -2 * MAX_AGE}

events = st.lists(
    st.one_of(
        st.tuples(st.just("valid"), st.integers(-3, 4)),
        st.tuples(st.sampled_from(["stale", "future"]), st.integers(-1, 3)),
        st.tuples(st.just("replay"), st.integers(0, 1000)),
        st.tuples(st.just("random"), st.binary(max_size=260)),
        st.tuples(st.just("random_in_session"), st.binary(min_size=24, max_size=240)),
        st.tuples(st.just("truncate"), st.integers(0, 240)),
        st.tuples(st.just("flip"), st.integers(0, 8 * 232 - 1)),
        st.tuples(st.just("nan"), st.integers(2, 25)),
    ),
    min_size=1,
    max_size=25,
)


class ReceiverModel:
    """What the receiver must do with a well-formed packet of unwrapped sequence number u and age."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.accepted = 0
        self.lost = 0

    def judge(self, u: int, age: float) -> RejectReason | None:
        if self.last is not None and u == self.last:
            return RejectReason.DUPLICATE
        if self.last is not None and u < self.last:
            return RejectReason.OLD
        if age > MAX_AGE:
            return RejectReason.STALE
        if age < -MAX_AGE:
            return RejectReason.FUTURE
        self.lost += 0 if self.last is None else u - self.last - 1
        self.last, self.accepted = u, self.accepted + 1
        return None


def corrupted(
    good: bytearray, kind: str, arg: int, key: bytes | None, session: int
) -> tuple[bytes, RejectReason]:
    """A damaged copy of a valid packet of ``session`` and the check that owns the damage (layout of
    wbc.link.packets; the id is read first)."""
    size = len(good)
    if kind == "truncate":
        data = bytes(good[:arg]) if arg < size else bytes(good) + bytes(arg - size + 1)
        return data, expected_reason(data, size, key, session)
    if kind == "flip":
        byte = (arg % (8 * size)) // 8
        good[byte] ^= 1 << (arg % 8)
        if byte == 3:  # another kind: judged as that kind (or refused as a kind the slave never takes)
            return bytes(good), expected_reason(bytes(good), size, key, session)
        owner = {0: RejectReason.MAGIC, 1: RejectReason.MAGIC, 2: RejectReason.VERSION}
        owner.update(dict.fromkeys(range(8, 16), RejectReason.SESSION))
        tag_start = size - 16 if key else size
        return bytes(good), owner.get(byte, RejectReason.AUTH if byte >= tag_start else RejectReason.CHECKSUM)
    struct.pack_into("<d", good, 8 * arg, math.nan)  # a timestamp or payload float, re-sealed
    return bytes(reseal(good, key)), RejectReason.NONFINITE


@settings(max_examples=150, deadline=None)
@given(script=events, keyed=st.booleans())
def test_receive_loop_accounts_for_every_datagram(script, keyed):
    """Random bytes, truncations, bit flips, sealed NaNs, replays, reordering, stale and future stamps:
    poll never raises, returns exactly the packets a model of the receiver accepts, and counts every
    rejection under the model's reason; sequence numbers wrap mid-run."""
    key = KEY if keyed else None
    model, expected = ReceiverModel(), dict.fromkeys(RejectReason, 0)
    history: list[tuple[bytes, int, float]] = []
    top = BASE
    clock = FakeClock(NOW)
    link = UdpLink.slave_end(key=key, clock=clock, max_age=MAX_AGE)
    master = UdpLink.master_end(link.address, key=key, clock=clock)
    try:
        handshake(master, link)
        codec = master.session.codecs[Kind.MASTER]  # the session's: its id, and its key when keyed
        base = link.counters.received
        for i, (kind, arg) in enumerate(script):
            if kind == "replay" and not history:
                kind, arg = "valid", 1
            if kind == "replay":
                data, u, age = history[arg % len(history)]
                reason = model.judge(u, age)
            elif kind in AGES:
                u, age = top + arg, AGES[kind]
                data = bytes(codec.encode(sample(i), u % M, NOW - age))
                history.append((data, u, age))
                top = max(top, u)
                reason = model.judge(u, age)
            elif kind == "random":
                data, reason = arg, expected_reason(arg, codec.size, key, codec.session)
            elif kind == "random_in_session":  # a real header (id, CRC) before random bytes
                data = bytes(codec.encode(sample(i), 0, NOW))[:16] + arg
                reason = expected_reason(data, codec.size, key, codec.session)
            else:
                good = bytearray(codec.encode(sample(i), 0, NOW))
                data, reason = corrupted(good, kind, arg, codec.key, codec.session)
            if reason is not None:
                expected[reason] += 1
            master.send_bytes(data)  # from the session's own address: every check is reached
            got = poll_until(link, base + i + 1)
            assert link.counters.rejected == expected, (i, kind)
            assert len(got) == (1 if reason is None else 0)
            if reason is None:
                assert link.last_header.seq == u % M
                _, want = codec.decode(data)
                assert got[0].position.tobytes() == want.position.tobytes()
                assert got[0].rotation.tobytes() == want.rotation.tobytes()
        counters = link.counters
        assert counters.received - base == len(script)
        assert counters.received == counters.accepted + counters.handshake_packets + counters.rejected_total
        assert (counters.accepted, counters.lost, counters.superseded) == (model.accepted, model.lost, 0)
    finally:
        link.close()
        master.close()


def test_poll_returns_only_the_newest_valid_message_of_a_burst():
    clock = FakeClock()
    slave = UdpLink.slave_end(clock=clock, receive_budget_s=1.0)  # one poll takes the whole burst
    master = UdpLink.master_end(slave.address, clock=clock)
    with slave, master:
        handshake(master, slave)
        for i in range(5):
            master.send(sample(i))
        old = bytes(master.session.codecs[Kind.MASTER].encode(sample(99), 1, clock.t))  # seq 1 < 4: old
        master.send_bytes(old)
        master.send_bytes(b"\x00" * 7)
        with delivered(slave, 7):  # all seven datagrams land before the single poll
            got = slave.poll()
        assert slave.counters.received == 1 + 7  # the HELLO, then the burst
        assert got is not None and got.position.tolist() == sample(4).position.tolist()
        assert slave.last_header.seq == 4
        c = slave.counters
        assert (c.accepted, c.superseded, c.rejected[RejectReason.OLD], c.rejected[RejectReason.SIZE]) == (
            5,
            4,
            1,
            1,
        )
        assert slave.poll() is None
        report = json.loads(json.dumps(slave.counters.as_dict()))
        assert report["rejected"]["old"] == 1 and report["accepted"] == 5


def test_a_poll_stops_at_refused_datagrams_once_its_budget_is_spent_but_drains_valid_ones():
    """A budget too small for even one datagram: a poll stops at each refused datagram (the check
    follows it), leaving the rest queued for the next polls, and counts the stop; a backlog of valid
    packets is still drained in one poll, its newest returned. Nothing is lost."""
    clock = FakeClock()
    slave = UdpLink.slave_end(clock=clock, receive_budget_s=1e-12)
    master = UdpLink.master_end(slave.address, clock=clock)
    with slave, master:
        handshake(master, slave)
        base, stops = slave.counters.received, slave.counters.budget_stops
        for i in range(10):
            master.send(sample(i))
        with delivered(slave, 10):
            assert slave.poll() is not None and slave.counters.received == base + 10
        assert slave.last_header.seq == 9 and slave.counters.budget_stops == stops
        junk = bytearray(master.encode(sample(10)))
        struct.pack_into("<Q", junk, 8, 12345)  # another session's id
        for _ in range(5):
            master.send_bytes(junk)
        master.send(sample(11))
        with delivered(slave, 6):
            for n in range(1, 6):
                assert slave.poll() is None and slave.counters.received == base + 10 + n
            assert slave.counters.budget_stops - stops == 5
            assert slave.poll() is not None and slave.last_header.seq == 11  # the valid one after the junk
        assert slave.counters.rejected[RejectReason.SESSION] == 5 and slave.counters.lost == 1


# ---------------------------------------------------------------- sequence numbers, age, keys


@given(u=st.integers(0, 2**40), d=st.integers(-(2**31) + 1, 2**31 - 1))
def test_sequence_delta_equals_the_unwrapped_difference(u, d):
    assert sequence_delta((u + d) % M, u % M) == d


def test_sequence_delta_at_the_edges():
    assert sequence_delta(0, M - 1) == 1
    assert sequence_delta(M - 1, 0) == -1
    assert sequence_delta(2**31 - 1, 0) == 2**31 - 1  # furthest "newer"
    assert sequence_delta(2**31, 0) == -(2**31)  # ambiguous half-way point counts as older


def test_duplicates_and_old_packets_are_rejected_across_the_wrap():
    clock = FakeClock()
    slave = UdpLink.slave_end(clock=clock)
    master = UdpLink.master_end(slave.address, clock=clock, initial_sequence=M - 2)
    with slave, master:
        handshake(master, slave)
        base = slave.counters.received
        sent = [bytes(master.encode(sample(i))) for i in range(4)]  # seq M−2, M−1, 0, 1
        for n, data in enumerate(sent, start=1):
            master.send_bytes(data)
            assert len(poll_until(slave, base + n)) == 1
        assert slave.last_header.seq == 1
        for n, data in enumerate([sent[1], sent[3], sent[0], sent[2]], start=5):
            master.send_bytes(data)
            assert poll_until(slave, base + n) == []
        rejected = slave.counters.rejected
        assert (rejected[RejectReason.OLD], rejected[RejectReason.DUPLICATE]) == (3, 1)
        master.encode(sample(9))  # seq 2 is encoded but never sent: a gap of one
        master.send(sample(10))
        assert len(poll_until(slave, base + 9)) == 1
        assert (slave.last_header.seq, slave.counters.lost, slave.counters.accepted) == (3, 1, 5)


def test_same_host_age_accepts_up_to_max_age_and_rejects_beyond():
    sender_clock, receiver_clock = FakeClock(10.0), FakeClock(10.0)
    slave = UdpLink.slave_end(clock=receiver_clock, max_age=0.0625)
    master = UdpLink.master_end(slave.address, clock=sender_clock)
    with slave, master:
        handshake(master, slave)
        base = slave.counters.received
        cases = [(10.0625, True), (math.nextafter(10.0625, math.inf), RejectReason.STALE), (9.9375, True)]
        cases.append((math.nextafter(9.9375, -math.inf), RejectReason.FUTURE))
        for n, (receive_time, outcome) in enumerate(cases, start=1):
            receiver_clock.t = receive_time
            master.send(sample(n))
            got = poll_until(slave, base + n)
            if outcome is True:
                assert len(got) == 1 and got[0].t == 10.0
            else:
                assert got == [] and slave.counters.rejected[outcome] == 1


def test_echo_age_works_with_unrelated_clocks():
    """FRI-style: RTT = now − t_echo − t_hold on the receiver's own clock; age ≈ RTT/2. The handshake
    gives the first echo, so every data packet of a session has one."""
    true_time = FakeClock(0.0)
    master_clock = lambda: true_time.t + 1000.0  # noqa: E731 - an offset clock
    slave = UdpLink.slave_end(clock=true_time, age_check=AgeCheck.ECHO, max_age=0.05)
    master = UdpLink.master_end(slave.address, clock=master_clock, age_check=AgeCheck.ECHO, max_age=0.05)
    with slave, master:
        master.poll()  # HELLO at 1000.000 (master clock)
        true_time.t = 0.004
        poll_until(slave, 1)  # WELCOME at 0.004, echoing 1000.000 after a hold of 0
        true_time.t = 0.008
        poll_until(master, 1)
        assert master.rtt == pytest.approx(0.008, abs=1e-9) and master.session is not None
        true_time.t = 0.010
        master.send(sample(0))  # echoes the WELCOME's 0.004, held 2 ms
        true_time.t = 0.020
        assert len(poll_until(slave, 2)) == 1 and slave.rtt == pytest.approx(0.014, abs=1e-9)
        true_time.t = 0.022
        slave.send(SlaveFeedback())  # echoes 1000.010, held 2 ms
        true_time.t = 0.030
        assert len(poll_until(master, 2)) == 1
        assert master.rtt == pytest.approx(0.018, abs=1e-9)  # 10 ms out + 8 ms back
        true_time.t = 0.035
        master.send(sample(1))  # echoes 0.022, held 5 ms
        true_time.t = 0.085  # 50 ms in flight, 46 ms more than the HELLO took: within 50
        assert len(poll_until(slave, 3)) == 1
        assert slave.rtt == pytest.approx(0.058, abs=1e-9)  # age ≈ 29 ms ≤ 50 ms
        master.send(sample(2))  # echoes 0.022, held 63 ms
        true_time.t = 0.300  # RTT 0.215 s, age ≈ 0.108 s > 0.05 s
        assert poll_until(slave, 4) == []
        assert slave.counters.rejected[RejectReason.STALE] == 1


@pytest.mark.parametrize(
    ("master_key", "slave_key", "accepted"),
    [(KEY, KEY, True), (OTHER_KEY, KEY, False), (None, KEY, False), (KEY, None, False)],
)
def test_hmac_keys_must_match(master_key, slave_key, accepted):
    """Mismatched keys: the HELLO itself is refused (auth) and no session opens."""
    slave = UdpLink.slave_end(key=slave_key)
    master = UdpLink.master_end(slave.address, key=master_key)
    with slave, master:
        master.poll()  # HELLO
        poll_until(slave, 1)
        assert slave.counters.rejected[RejectReason.AUTH] == (0 if accepted else 1)
        assert slave.counters.handshake_packets == (1 if accepted else 0)
        if not accepted:
            assert master.send(sample(1)) is False and master.counters.send_skipped == 1
            return
        poll_until(master, 1)
        master.send(sample(1))
        assert len(poll_until(slave, 2)) == 1
        slave.send(SlaveFeedback(status=5))  # and back: the reply is authenticated too
        assert poll_until(master, 2)[0].status == 5


# ---------------------------------------------------------------- addressing, sending, lifecycle


def test_slave_replies_to_its_sessions_master_and_binds_loopback_by_default():
    slave = UdpLink.slave_end()
    master = UdpLink.master_end(slave.address)
    with slave, master:
        assert slave.address[0] == "127.0.0.1" and master.address[0] == "127.0.0.1"
        assert slave.send(SlaveFeedback()) is False and slave.counters.send_skipped == 1
        handshake(master, slave)
        assert slave.peer is None  # pending until the first data packet confirms the session
        master.send(sample(1))
        poll_until(slave, 2)
        assert slave.peer == master.address
        feedback = SlaveFeedback(status=Status.ENGAGED | Status.FORCE_FEEDBACK)
        feedback.force[:] = [0.5, -0.25, 1.0]
        assert slave.send(feedback) is True
        got = poll_until(master, 2)
        assert got[0].force.tolist() == [0.5, -0.25, 1.0]
        assert Status(got[0].status) == Status.ENGAGED | Status.FORCE_FEEDBACK
        assert (slave.counters.sent, master.counters.sent) == (1, 1)


def test_a_message_the_peer_would_reject_raises_and_uses_no_sequence_number():
    slave = UdpLink.slave_end()
    master = UdpLink.master_end(slave.address)
    with slave, master:
        handshake(master, slave)
        bad = sample(1)
        bad.velocity[1] = math.nan
        with pytest.raises(ValueError, match="velocity"):
            master.send(bad)
        assert master.counters.sent == 0
        master.send(sample(2))
        poll_until(slave, 2)
        assert (slave.last_header.seq, slave.counters.lost) == (0, 0)


def test_poll_after_close_returns_none_without_raising():
    link = UdpLink.slave_end()
    link.close()
    assert link.poll() is None
    assert link.counters.receive_errors == 1


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"reply_to_sender": False}, "peer"),
        ({"max_age": 0.0}, "max_age"),
        ({"max_age": math.nan}, "max_age"),
        ({"port": 70000}, "port"),
        ({"key": b"short"}, "key"),
        ({"initial_sequence": M}, "initial_sequence"),
        ({"max_drain": 0}, "max_drain"),
        ({"peer": ("127.0.0.1", "9")}, "peer"),
    ],
)
def test_bad_link_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        UdpLink.slave_end(**kwargs)


def test_both_ends_and_the_impairment_satisfy_the_link_protocol():
    slave = UdpLink.slave_end()
    master = ImpairedLink(UdpLink.master_end(slave.address), NetworkConfig(delay_ms=1.0))
    with slave:
        assert isinstance(slave, LinkProtocol) and isinstance(master, LinkProtocol)
        master.close()


# ---------------------------------------------------------------- impairments


def impaired_pair(config: NetworkConfig, clock) -> tuple[ImpairedLink, UdpLink]:
    """An impaired master end and a slave end, their session open (the handshake is not impaired)."""
    slave = UdpLink.slave_end(clock=clock, max_age=1.0)
    master = UdpLink.master_end(slave.address, clock=clock)
    handshake(master, slave)
    return ImpairedLink(master, config), slave


def run_fake_time(
    config: NetworkConfig, n: int, send_every: float, step: float
) -> tuple[list[float], UdpLink]:
    """Send n samples every ``send_every`` s of fake time, pumping every ``step``; the slave's latencies."""
    clock = FakeClock(0.0)
    master, slave = impaired_pair(config, clock)
    latencies = []
    next_send, sent = 0.0, 0
    with slave:
        while sent < n or master.pending:
            if sent < n and clock.t >= next_send:
                master.send(sample(sent))
                sent, next_send = sent + 1, next_send + send_every
            master.pump(clock.t)
            latencies += [clock.t - msg.t for msg in poll_until(slave, 1 + master.impairment.released)]
            clock.t += step
        master.close()
    return latencies, slave


def test_loss_rate_is_binomial():
    n, p = 1000, 0.2
    clock = FakeClock()
    master, slave = impaired_pair(NetworkConfig(loss=p, seed=3), clock)
    with slave:
        for chunk in range(0, n, 50):
            for i in range(chunk, chunk + 50):
                master.send(sample(i))
            poll_until(slave, 1 + master.impairment.released)
        dropped = master.impairment.dropped
        assert master.impairment.offered == n == dropped + master.impairment.released
        assert slave.counters.accepted == n - dropped
        sigma = math.sqrt(p * (1 - p) / n)
        assert abs(slave.counters.accepted / n - (1 - p)) < 4 * sigma
        assert 0 <= dropped - slave.counters.lost <= 10  # gaps seen = drops, but the leading/trailing ones
        master.close()


def test_delay_is_applied_before_the_socket_fake_clock():
    delay, step = 20e-3, 2**-10
    latencies, slave = run_fake_time(NetworkConfig(delay_ms=20.0), n=60, send_every=1e-3, step=step)
    assert len(latencies) == 60 == slave.counters.accepted
    assert min(latencies) >= delay - 1e-12
    assert max(latencies) <= delay + step + 1e-12


def test_delay_real_clock():
    """Real monotonic time: no packet arrives sooner than D after it was stamped, all arrive, in order.
    (That it arrives within a step of D is the fake clock's test above; how close on this machine is
    the link benchmark's, ``teleop bench link``.)"""
    delay = 15e-3
    slave = UdpLink.slave_end(max_age=60.0)
    master_end = UdpLink.master_end(slave.address)
    handshake(master_end, slave)
    master = ImpairedLink(master_end, NetworkConfig(delay_ms=15.0))
    latencies, seqs = [], []
    with slave:
        start, sent = time.monotonic(), 0
        while sent < 30 or master.pending or slave.counters.received < 1 + 30:
            now = time.monotonic()
            if sent < 30 and now >= start + 1e-3 * sent:
                master.send(sample(sent))
                sent += 1
            master.pump(time.monotonic())
            msg = slave.poll()
            if msg is not None:
                latencies.append(time.monotonic() - msg.t)
                seqs.append(slave.last_header.seq)
            assert now - start < 60.0, "the link stalled"  # a bound on a hang, not a figure
        master.close()
    assert min(latencies) >= delay
    assert slave.counters.accepted == 30 and slave.counters.rejected_total == 0  # every packet arrived
    assert seqs == sorted(seqs)


def test_uniform_jitter_spreads_latency_within_its_bounds():
    delay, jitter, step = 20e-3, 5e-3, 2**-12
    config = NetworkConfig(delay_ms=20.0, jitter_ms=5.0, seed=7)
    latencies, _ = run_fake_time(
        config, n=200, send_every=11e-3, step=step
    )  # > 2·jitter apart: no reordering
    assert len(latencies) == 200
    assert min(latencies) >= delay - jitter - 1e-12 and max(latencies) <= delay + jitter + step + 1e-12
    assert min(latencies) < delay - 0.8 * jitter and max(latencies) > delay + 0.8 * jitter
    assert statistics.stdev(latencies) == pytest.approx(jitter / math.sqrt(3), rel=0.15)


def test_normal_jitter_has_the_configured_mean_and_spread():
    delay, sigma, n = 30e-3, 3e-3, 300
    config = NetworkConfig(delay_ms=30.0, jitter_ms=3.0, jitter="normal", seed=11)
    latencies, _ = run_fake_time(config, n=n, send_every=25e-3, step=2**-12)
    assert len(latencies) == n
    assert statistics.mean(latencies) == pytest.approx(delay, abs=4 * sigma / math.sqrt(n) + 2**-12)
    assert statistics.stdev(latencies) == pytest.approx(sigma, rel=0.2)


@pytest.mark.parametrize("reorder", [True, False])
def test_jitter_reorders_packets_only_when_allowed(reorder):
    config = NetworkConfig(delay_ms=10.0, jitter_ms=4.0, reorder=reorder, seed=5)
    latencies, slave = run_fake_time(config, n=200, send_every=1e-3, step=2**-11)
    c = slave.counters
    assert c.received - c.handshake_packets == 200 == c.accepted + c.rejected[RejectReason.OLD]
    if reorder:
        assert c.rejected[RejectReason.OLD] > 20 and c.lost == c.rejected[RejectReason.OLD]
    else:
        assert c.rejected[RejectReason.OLD] == 0 and c.lost == 0
        assert min(latencies) >= 6e-3 - 1e-12


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"delay_ms": -1.0}, "delay_ms"),
        ({"delay_ms": math.inf}, "delay_ms"),
        ({"jitter_ms": -0.1}, "jitter_ms"),
        ({"loss": 1.5}, "loss"),
        ({"loss": math.nan}, "loss"),
        ({"jitter": "pareto"}, "jitter"),
        ({"seed": 1.5}, "seed"),
        ({"delay_ms": "10"}, "delay_ms"),
    ],
)
def test_network_config_names_the_bad_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        NetworkConfig(**kwargs)


# ---------------------------------------------------------------- watchdog


def test_watchdog_trips_exactly_past_the_timeout():
    dog = Watchdog(timeout_s=0.0625)
    assert dog.check(0.0) and dog.trips == 0  # never fed: expired, but nothing tripped
    dog.feed(1.0)
    assert not dog.check(1.0) and not dog.check(1.0625)
    assert dog.check(math.nextafter(1.0625, math.inf)) and dog.trips == 1
    assert dog.check(5.0) and dog.trips == 1  # still expired, no new trip
    dog.feed(6.0)
    assert not dog.check(6.03)
    assert dog.check(7.0) and dog.trips == 2
    dog.reset()
    assert dog.check(7.0) and dog.trips == 0


def test_watchdog_default_timeout_is_50_ms():
    dog = Watchdog()
    dog.feed(10.0)
    assert not dog.check(10.0 + 0.05)
    assert dog.check(math.nextafter(10.0 + 0.05, math.inf))
    assert dog.check(math.nan)  # a broken clock is never "alive"


@given(st.lists(st.tuples(st.booleans(), st.integers(0, 120)), max_size=60))
def test_watchdog_matches_a_model(script):
    """Times on a 2⁻¹⁰ s grid are exact in binary, so "no feed for > timeout" has no rounding edge."""
    tick = 2**-10
    timeout = 50 * tick
    dog = Watchdog(timeout)
    now, last_feed, alive, trips = 0.0, None, False, 0
    for is_feed, ticks in script:
        now += ticks * tick
        if is_feed:
            dog.feed(now)
            last_feed, alive = now, True
            continue
        expired = last_feed is None or now - last_feed > timeout
        if expired and alive:
            trips, alive = trips + 1, False
        assert dog.check(now) == expired
        assert dog.trips == trips


def test_watchdog_rejects_bad_arguments():
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="timeout_s"):
            Watchdog(bad)
    with pytest.raises(ValueError, match="now"):
        Watchdog().feed(math.nan)
