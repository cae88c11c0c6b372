"""The UDP transport of the link: one non-blocking socket per end, the peer pinned in the kernel.

The protocol (sessions, order, age, counters) is :class:`wbc.link.endpoint.LinkEndpoint`'s; this module
moves its datagrams. The master end's socket is ``connect``-ed to the slave's address from the start;
the slave end ``connect``-s its socket to the master's address when a session is confirmed and
dissolves the association again (``connect`` to AF_UNSPEC) once that master has been silent for the
takeover time. A connected UDP socket is delivered only its peer's datagrams: while a session is live,
a flood from any other address is dropped by the kernel and never costs the control loop a system
call, nor fills the socket's buffer ahead of the master's packets. (A flood that forges the master's
own source address still reaches the loop; it is then shed by the session id and tag, at most
``max_drain`` datagrams per poll.)
"""

from __future__ import annotations

import ctypes
import os
import socket
from typing import Any

from wbc.link.endpoint import (
    AgeCheck,
    LinkCounters,
    LinkEndpoint,
    LinkProtocol,
    sequence_delta,
)
from wbc.link.packets import Kind

__all__ = ["AgeCheck", "LinkCounters", "LinkProtocol", "UdpLink", "sequence_delta"]

#: Receive buffer: larger than any valid packet, so an oversized datagram shows up as a size error.
_RX_BUFFER_SIZE = 2048


class _SockaddrUnspec(ctypes.Structure):
    _fields_ = [("family", ctypes.c_ushort), ("data", ctypes.c_char * 14)]


_LIBC = ctypes.CDLL(None, use_errno=True)


def _disconnect(sock: socket.socket) -> None:
    """Dissolve a UDP socket's association (POSIX: connect to an address of family AF_UNSPEC)."""
    address = _SockaddrUnspec(socket.AF_UNSPEC)
    if _LIBC.connect(sock.fileno(), ctypes.byref(address), ctypes.sizeof(address)) != 0:
        error = ctypes.get_errno()
        raise OSError(error, f"could not dissolve the UDP association: {os.strerror(error)}")


def _bound_socket(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to ``host:port``, an explicit port even when ``port`` is 0.

    Dissolving a UDP association (unpinning) releases a port the kernel picked at ``bind``, but never
    one the caller named: so an ephemeral port is picked first and then bound by its number."""
    for _ in range(16):
        chosen = port
        if chosen == 0:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind((host, 0))
                chosen = probe.getsockname()[1]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((host, chosen))
            return sock
        except OSError:
            sock.close()
            if port != 0:
                raise
    raise OSError(f"no free UDP port on {host} after 16 tries")


class UdpLink(LinkEndpoint):
    """One end of the link over UDP: sends ``send_kind`` data packets, receives ``receive_kind`` ones.

    Binds ``host:port`` (loopback and an ephemeral port unless asked otherwise). The master end
    (``send_kind`` MASTER) sends to ``peer``; the slave end learns its master from the handshake
    (``reply_to_sender``, the default of :meth:`slave_end`). The other options are the endpoint's.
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
        **options: Any,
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
        if (Kind(send_kind), Kind(receive_kind)) not in (
            (Kind.MASTER, Kind.FEEDBACK),
            (Kind.FEEDBACK, Kind.MASTER),
        ):
            raise ValueError(
                f"send_kind/receive_kind: MASTER/FEEDBACK or FEEDBACK/MASTER, got {send_kind}/{receive_kind}"
            )
        super().__init__(Kind(send_kind) is Kind.MASTER, **options)
        self._rx = bytearray(_RX_BUFFER_SIZE)
        self._rx_view = memoryview(self._rx)
        self._pinned_to: object = None
        self._sock = _bound_socket(host, port)
        try:
            self._peer = None
            if peer is not None:
                self._peer = (socket.gethostbyname(peer[0]), peer[1])
                self._sock.connect(self._peer)
        except OSError:
            self._sock.close()
            raise

    @classmethod
    def master_end(cls, peer: tuple[str, int], **kwargs: Any) -> UdpLink:
        """The master's end: sends MasterSample to ``peer``, receives SlaveFeedback."""
        return cls(Kind.MASTER, Kind.FEEDBACK, peer=peer, **kwargs)

    @classmethod
    def slave_end(cls, **kwargs: Any) -> UdpLink:
        """The slave's end: receives MasterSample from the master of its session, replies SlaveFeedback."""
        kwargs.setdefault("reply_to_sender", True)
        return cls(Kind.FEEDBACK, Kind.MASTER, **kwargs)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        return self._sock.getsockname()

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where the next data packet goes: the session's peer (the master end: the slave's address)."""
        if self.session is not None:
            return self.session.peer
        return self._peer

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the transport
    def _receive(self) -> tuple[memoryview, object] | None:
        while True:
            try:
                n, address = self._sock.recvfrom_into(self._rx)
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionError:  # an ICMP error for an earlier send (the peer is not there)
                self._counters.receive_errors += 1
                continue
            except OSError:
                self._counters.receive_errors += 1
                return None
            return self._rx_view[:n], address

    def _transmit(self, data: bytes | bytearray | memoryview, peer: object) -> bool:
        try:
            if self._peer is not None or self._pinned_to == peer:
                self._sock.send(data)
            else:
                self._sock.sendto(data, peer)
        except OSError:
            return False
        return True

    def _default_peer(self) -> object:
        return self._peer

    def _pin(self, peer: object) -> None:
        try:
            self._sock.connect(peer)
            self._pinned_to = peer
        except OSError:
            self._counters.receive_errors += 1

    def _unpin(self) -> None:
        if self._pinned_to is None:
            return
        try:
            _disconnect(self._sock)
            self._pinned_to = None
        except OSError:
            self._counters.receive_errors += 1
