"""The UDP link between master and slave: send a message, poll for the newest valid one.

Each end owns one non-blocking UDP socket. ``send`` stamps the packet with the end's clock, the next
sequence number and the FRI-style echo of the newest peer packet (its ``t_send`` and how long it was
held), so the peer can measure the round trip

    RTT = now − t_echo − t_hold

on its own clock. ``poll`` drains the socket and returns only the newest valid message; every other
datagram is either accepted-then-superseded or rejected and counted under a :class:`RejectReason`:
the codec's checks (size … rotation), then sequence order (duplicate / old, 32-bit serial-number
arithmetic), then age (stale / from the future). ``poll`` never raises on what arrives.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

from wbc.link.packets import (
    NO_ECHO,
    SEQUENCE_MODULUS,
    Kind,
    PacketCodec,
    PacketError,
    PacketHeader,
    RejectReason,
)

_HALF_MODULUS = SEQUENCE_MODULUS // 2
#: Receive buffer: larger than any valid packet, so an oversized datagram shows up as a size error.
_RX_BUFFER_SIZE = 2048


def sequence_delta(new: int, last: int) -> int:
    """Signed distance ``new − last`` in 32-bit serial-number arithmetic (RFC 1982).

    d = ((new − last + 2³¹) mod 2³²) − 2³¹ ∈ [−2³¹, 2³¹): d > 0 newer, d = 0 duplicate, d < 0 older
    (the ambiguous d = −2³¹ counts as older).
    """
    return (new - last + _HALF_MODULUS) % SEQUENCE_MODULUS - _HALF_MODULUS


class AgeCheck(StrEnum):
    """How a receiver estimates a packet's age for the ``max_age`` test."""

    #: No age test.
    NONE = "none"
    #: age = now − t_send; both ends read the same monotonic clock (same host, or PTP/chrony).
    SAME_HOST = "same_host"
    #: age ≈ RTT / 2 from the echoed timestamp; works with unrelated clocks, skipped before the first echo.
    ECHO = "echo"


@dataclass
class LinkCounters:
    """What one end of the link has seen; ``received == accepted + rejected_total``.

    ``superseded`` counts accepted packets that a newer one replaced within the same poll; ``lost``
    counts sequence numbers skipped by accepted packets (dropped or arrived too late).
    """

    sent: int = 0
    send_errors: int = 0
    send_skipped: int = 0
    received: int = 0
    receive_errors: int = 0
    accepted: int = 0
    superseded: int = 0
    lost: int = 0
    rejected: dict[RejectReason, int] = field(default_factory=lambda: dict.fromkeys(RejectReason, 0))

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, Any]:
        """Plain, JSON-ready copy (reason names as keys)."""
        counts = {name: getattr(self, name) for name in self.__dataclass_fields__ if name != "rejected"}
        counts["rejected"] = {reason.value: n for reason, n in self.rejected.items()}
        return counts


@runtime_checkable
class LinkProtocol(Protocol):
    """One end of the master ↔ slave link, as the controller, impairments and tests see it."""

    def send(self, msg: Any) -> bool:
        """Send ``msg`` to the peer; False when it could not be handed to the network."""
        ...

    def poll(self) -> Any | None:
        """The newest valid message received since the last poll, or None."""
        ...

    @property
    def counters(self) -> LinkCounters: ...

    def close(self) -> None: ...


class UdpLink:
    """One end of the link: sends ``send_kind`` packets and receives ``receive_kind`` packets.

    Binds ``host:port`` (loopback and an ephemeral port unless asked otherwise). Packets go to
    ``peer``; with ``reply_to_sender`` they go to whoever sent the newest valid packet (the slave end).
    With a ``key``, packets carry an HMAC tag and untagged or wrongly tagged ones are rejected.
    ``clock`` is the monotonic clock used for stamps and ages (seconds).

    The message returned by :meth:`poll` belongs to the link and stays valid until the next poll;
    use its ``copy_from`` to keep it.
    """

    def __init__(
        self,
        send_kind: Kind,
        receive_kind: Kind,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        peer: tuple[str, int] | None = None,
        reply_to_sender: bool = False,
        key: bytes | None = None,
        max_age: float = 0.05,
        age_check: AgeCheck = AgeCheck.SAME_HOST,
        clock: Callable[[], float] = time.monotonic,
        initial_sequence: int = 0,
        max_drain: int = 256,
    ) -> None:
        if not isinstance(host, str):
            raise TypeError(f"host: expected str, got {type(host).__name__}")
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"port: must be an int in [0, 65535], got {port!r}")
        if peer is not None and not (
            isinstance(peer, tuple) and len(peer) == 2 and isinstance(peer[0], str) and type(peer[1]) is int
        ):
            raise ValueError(f"peer: expected (host, port) or None, got {peer!r}")
        if peer is None and not reply_to_sender:
            raise ValueError("peer: give a peer address, or reply_to_sender=True")
        if not (math.isfinite(max_age) and max_age > 0.0):
            raise ValueError(f"max_age: must be finite and > 0 s, got {max_age}")
        if not callable(clock):
            raise TypeError("clock: must be callable")
        if not (isinstance(initial_sequence, int) and 0 <= initial_sequence < SEQUENCE_MODULUS):
            raise ValueError(f"initial_sequence: must be an int in [0, 2^32), got {initial_sequence!r}")
        if not (isinstance(max_drain, int) and max_drain >= 1):
            raise ValueError(f"max_drain: must be an int >= 1, got {max_drain!r}")
        self._tx_codec = PacketCodec(Kind(send_kind), key)
        self._rx_codec = PacketCodec(Kind(receive_kind), key)
        self.age_check = AgeCheck(age_check)
        self.max_age = max_age
        self.clock = clock
        self.reply_to_sender = reply_to_sender
        self.max_drain = max_drain
        self._peer = peer
        self._seq = initial_sequence
        self._counters = LinkCounters()
        self._rx = bytearray(_RX_BUFFER_SIZE)
        self._rx_view = memoryview(self._rx)
        self._latest = self._rx_codec.new_message()
        self._scratch = self._rx_codec.new_message()
        self._latest_header = PacketHeader()
        self._scratch_header = PacketHeader()
        self._rtt = math.nan
        self.reset_peer()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise

    @classmethod
    def master_end(cls, peer: tuple[str, int], **kwargs: Any) -> UdpLink:
        """The master's end: sends MasterSample to ``peer``, receives SlaveFeedback."""
        return cls(Kind.MASTER, Kind.FEEDBACK, peer=peer, **kwargs)

    @classmethod
    def slave_end(cls, **kwargs: Any) -> UdpLink:
        """The slave's end: receives MasterSample, replies SlaveFeedback to the newest valid sender."""
        kwargs.setdefault("reply_to_sender", True)
        return cls(Kind.FEEDBACK, Kind.MASTER, **kwargs)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        return self._sock.getsockname()

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where the next packet goes."""
        return self._peer

    @property
    def counters(self) -> LinkCounters:
        return self._counters

    @property
    def last_header(self) -> PacketHeader:
        """Transport fields of the message the last successful poll returned."""
        return self._latest_header

    @property
    def rtt(self) -> float:
        """Newest round-trip estimate (s) from an accepted packet's echo; NaN before the first."""
        return self._rtt

    def reset_peer(self) -> None:
        """Forget the peer's sequence and echo (a new session, e.g. after the peer restarted)."""
        self._last_seq: int | None = None
        self._peer_t_send = 0.0
        self._peer_t_received: float | None = None

    def encode(self, msg: Any) -> memoryview:
        """Stamp and encode ``msg`` as the next packet (consumes a sequence number); see ``send``.

        The view stays valid until the next encode. Raises ValueError naming the field for a
        message the peer would reject; then no sequence number is used.
        """
        now = self.clock()
        if self._peer_t_received is None:
            t_echo, t_hold = 0.0, NO_ECHO
        else:
            t_echo, t_hold = self._peer_t_send, max(0.0, now - self._peer_t_received)
        data = self._tx_codec.encode(msg, self._seq, now, t_echo, t_hold)
        self._seq = (self._seq + 1) % SEQUENCE_MODULUS
        return data

    def send_bytes(self, data: bytes | bytearray | memoryview) -> bool:
        """Hand one datagram to the socket, addressed to the current peer; never raises."""
        if self._peer is None:
            self._counters.send_skipped += 1
            return False
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            self._counters.send_errors += 1
            return False
        self._counters.sent += 1
        return True

    def send(self, msg: Any) -> bool:
        """Encode ``msg`` and send it; False (counted) when no peer is known or the socket refused."""
        return self.send_bytes(self.encode(msg))

    def poll(self) -> Any | None:
        """Drain up to ``max_drain`` datagrams; return the newest valid message or None."""
        now = self.clock()
        got = False
        counters = self._counters
        for _ in range(self.max_drain):
            try:
                n, address = self._sock.recvfrom_into(self._rx)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionError:
                counters.receive_errors += 1
                continue
            except OSError:
                counters.receive_errors += 1
                break
            counters.received += 1
            reason = self._check(n, now)
            if reason is not None:
                counters.rejected[reason] += 1
                continue
            self._accept(now, address)
            if got:
                counters.superseded += 1
            got = True
        return self._latest if got else None

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check(self, n: int, now: float) -> RejectReason | None:
        """Decode into the scratch message, then test sequence order and age; the first failed reason."""
        header = self._scratch_header
        try:
            self._rx_codec.decode(self._rx_view[:n], header, self._scratch)
        except PacketError as error:
            return error.reason
        if self._last_seq is not None:
            delta = sequence_delta(header.seq, self._last_seq)
            if delta == 0:
                return RejectReason.DUPLICATE
            if delta < 0:
                return RejectReason.OLD
        age = self._age(header, now)
        if age > self.max_age:
            return RejectReason.STALE
        if age < -self.max_age:
            return RejectReason.FUTURE
        return None

    def _age(self, header: PacketHeader, now: float) -> float:
        """Estimated age of the packet (s); 0 when it cannot be estimated."""
        if self.age_check is AgeCheck.SAME_HOST:
            return now - header.t_send
        if self.age_check is AgeCheck.ECHO and header.has_echo:
            return 0.5 * (now - header.t_echo - header.t_hold)
        return 0.0

    def _accept(self, now: float, address: tuple[str, int]) -> None:
        header = self._scratch_header
        counters = self._counters
        counters.accepted += 1
        if self._last_seq is not None:
            counters.lost += sequence_delta(header.seq, self._last_seq) - 1
        self._last_seq = header.seq
        self._peer_t_send = header.t_send
        self._peer_t_received = now
        if header.has_echo:
            self._rtt = now - header.t_echo - header.t_hold
        if self.reply_to_sender:
            self._peer = address
        self._latest, self._scratch = self._scratch, self._latest
        self._latest_header, self._scratch_header = self._scratch_header, self._latest_header
