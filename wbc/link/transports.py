"""Choosing a link's transport from the command line's options: UDP or Zenoh, same protocol."""

from __future__ import annotations

from dataclasses import dataclass, field

from wbc.link.endpoint import AgeCheck, LinkEndpoint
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
    """The link end the options describe."""
    age = AgeCheck.ECHO if options.remote else AgeCheck.SAME_HOST
    if options.kind == "udp":
        if options.address is None:
            raise ValueError("a UDP link needs the slave's HOST:PORT")
        if master:
            return UdpLink.master_end(options.address, key=key, age_check=age, **options.extra)
        host, port = options.address
        return UdpLink.slave_end(host=host, port=port, key=key, age_check=age, **options.extra)
    if options.kind == "zenoh":
        from wbc.link.zenoh_link import ZenohLink

        return ZenohLink(
            master, listen=options.listen, connect=options.connect, key=key, age_check=age, **options.extra
        )
    raise ValueError(f"unknown link {options.kind!r}; use 'udp' or 'zenoh'")
