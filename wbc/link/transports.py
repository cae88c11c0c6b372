"""Choosing a link's transport from the command line's options: UDP or Zenoh, same protocol."""

from __future__ import annotations

from dataclasses import dataclass, field

from wbc.link.endpoint import AgeCheck, LinkEndpoint
from wbc.link.keys import LinkConfigError
from wbc.link.udp import UdpLink


@dataclass(frozen=True)
class LinkOptions:
    """Which transport and where: ``kind`` "udp" (``address``: the slave's HOST:PORT, bound by the slave,
    sent to by the master) or "zenoh" (``listen``/``connect`` endpoints); ``remote`` judges ages from
    round trips (the peer's clock is another machine's)."""

    kind: str = "udp"
    address: tuple[str, int] | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    remote: bool = False
    extra: dict = field(default_factory=dict)


def open_link(options: LinkOptions, master: bool, key: bytes | None) -> LinkEndpoint:
    """The link end the options describe; LinkConfigError (one line) when the network refuses it (a
    port in use, a host that does not resolve, a Zenoh endpoint that cannot be opened)."""
    age = AgeCheck.ECHO if options.remote else AgeCheck.SAME_HOST
    if options.kind == "udp":
        if options.address is None:
            raise ValueError("a UDP link needs the slave's HOST:PORT")
        host, port = options.address
        try:
            if master:
                return UdpLink.master_end(options.address, key=key, age_check=age, **options.extra)
            return UdpLink.slave_end(host=host, port=port, key=key, age_check=age, **options.extra)
        except OSError as error:
            what = "--to" if master else "--listen"
            raise LinkConfigError(f"{what} {host}:{port}: {error.strerror or error}") from None
    if options.kind == "zenoh":
        from wbc.link.zenoh_link import ZenohLink

        try:
            return ZenohLink(
                master,
                listen=options.listen,
                connect=options.connect,
                key=key,
                age_check=age,
                **options.extra,
            )
        except Exception as error:  # noqa: BLE001 — zenoh raises its own ZError
            endpoints = " ".join((*options.listen, *options.connect))
            first = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise LinkConfigError(f"zenoh {endpoints}: cannot open the session ({first})") from None
    raise ValueError(f"unknown link {options.kind!r}; use 'udp' or 'zenoh'")
