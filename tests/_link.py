"""Helpers shared by the link tests: a clock set by hand, resealing an edited packet, opening a session
between two real link ends, waiting for datagrams the kernel has yet to deliver, and for another
process to bind its port."""

from __future__ import annotations

import hashlib
import hmac
import select
import struct
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager

#: How long the helpers wait before they call it a hang (s). A bound on a failure, not a figure: on a
#: busy machine the wait may take long, and it ends as soon as its condition holds.
HANG_S = 30.0
#: The HMAC tag's length at the end of a keyed packet (bytes).
TAG = 16


class FakeClock:
    """A clock the test sets by hand (seconds)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def reseal(data: bytearray, key: bytes | None, sign: bool = True) -> bytearray:
    """Recompute the trailing CRC32 of an edited packet with the standard library, and with ``key`` its
    HMAC tag too — or, ``sign`` false, leave the old tag, as an attacker without the key can."""
    crc_offset = len(data) - 4 - (TAG if key else 0)
    struct.pack_into("<I", data, crc_offset, zlib.crc32(data[:crc_offset]))
    if key and sign:
        data[crc_offset + 4 :] = hmac.new(key, data[: crc_offset + 4], hashlib.sha256).digest()[:TAG]
    return data


def handshake(master, slave, timeout: float = HANG_S) -> None:
    """Poll both ends until the master holds a session (HELLO → WELCOME over the real transport); the
    slave's stays pending until its first data packet. Works with fake clocks: the first poll of a
    master without a session always says HELLO."""
    deadline = time.monotonic() + timeout
    while master.session is None:
        master.poll()
        slave.poll()
        master.poll()
        assert time.monotonic() < deadline, "no session within the timeout"
        if master.session is None:
            time.sleep(1e-3)


@contextmanager
def delivered(link, n: int, timeout: float = HANG_S) -> Iterator[None]:
    """Within the block, ``link`` (a UdpLink) reads its next ``n`` datagrams as if all had landed: each
    of those reads first waits until the socket holds a datagram, so a poll never finds the socket
    empty only because the kernel is still delivering what was sent (a burst must be queued whole
    before the poll under test). Use it only for datagrams that do reach the socket."""
    receive, left, own = link._receive, [n], "_receive" in vars(link)

    def waiting():
        if left[0] > 0:
            ready, _, _ = select.select([link._sock], [], [], timeout)
            assert ready, f"{left[0]} of {n} datagrams never arrived"
            left[0] -= 1
        return receive()

    link._receive = waiting
    try:
        yield
    finally:
        if own:
            link._receive = receive
        else:
            del link._receive  # the class's own method again


def udp_port_bound(port: int, host: str = "127.0.0.1") -> bool:
    """Whether some process holds a UDP socket bound to ``host:port`` (read from /proc/net/udp, so
    probing never takes the port from the process about to bind it)."""
    a, b, c, d = (int(part) for part in host.split("."))
    local = f"{d:02X}{c:02X}{b:02X}{a:02X}:{port:04X}"
    anywhere = f"00000000:{port:04X}"
    with open("/proc/net/udp") as table:
        return any(line.split()[1] in (local, anywhere) for line in list(table)[1:])


def wait_until_bound(port: int, process=None, timeout: float = HANG_S) -> None:
    """Wait until a process (``process``, a Popen, still running) has bound UDP ``port`` on loopback:
    it has built what it needs and listens."""
    deadline = time.monotonic() + timeout
    while not udp_port_bound(port):
        assert process is None or process.poll() is None, f"the process ended ({process.returncode})"
        assert time.monotonic() < deadline, f"nothing bound UDP port {port} within {timeout} s"
        time.sleep(0.05)
