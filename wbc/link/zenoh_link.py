"""The Zenoh transport of the link (eclipse-zenoh, peer mode; a router optional): for sites beyond one LAN.

The same authenticated session packets as over UDP (wbc.link.endpoint) travel as Zenoh samples: the
master publishes on ``<prefix>/master`` and subscribes to ``<prefix>/slave``, the slave the other way
round. Publishers are *express* (no batching), REAL_TIME priority and DROP congestion control: a late
sample is worth nothing to a 1 kHz loop. Received samples wait in a Zenoh ring channel of
``queue_size`` (oldest dropped when full), which ``poll`` drains without blocking; nothing runs Python
in Zenoh's threads.

Zenoh has no source address to pin, so every sample counts as coming from one peer (``ZENOH_PEER``):
the session id and, with a key, the session tag are what tie packets to the session. An end listens
on ``listen`` endpoints and/or connects to ``connect`` endpoints (``tcp/host:7447``, ``udp/…``,
``quic/…``); multicast scouting is off, so peers meet only where they are told to.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from wbc.link.endpoint import LinkEndpoint

#: The key expression prefix of the link's two topics.
DEFAULT_PREFIX = "wbc-teleop/arm"
#: Every Zenoh sample's "address": Zenoh gives none.
ZENOH_PEER = "zenoh"


def import_zenoh() -> Any:
    """The ``zenoh`` module, or ImportError telling how to install it."""
    try:
        import zenoh
    except ImportError as exc:  # pragma: no cover - zenoh is a dependency
        raise ImportError(
            "the Zenoh link needs eclipse-zenoh; install it with `pip install eclipse-zenoh`"
        ) from exc
    return zenoh


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint ``proto/host:port`` (brackets of an IPv6 address removed)."""
    _, _, address = endpoint.partition("/")
    host, sep, port = address.rpartition(":")
    if not endpoint.count("/") or not sep or not host or not port.isdigit():
        raise ValueError(f"expected a Zenoh endpoint such as tcp/127.0.0.1:7447, got {endpoint!r}")
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def zenoh_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> Any:
    """A peer-mode Zenoh configuration: these endpoints, multicast scouting off."""
    zenoh = import_zenoh()
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


class ZenohLink(LinkEndpoint):
    """One end of the link over Zenoh (module docstring); the protocol options are the endpoint's."""

    addressed = False

    def __init__(
        self,
        master: bool,
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        prefix: str = DEFAULT_PREFIX,
        queue_size: int = 256,
        **options: Any,
    ) -> None:
        for endpoint in (*listen, *connect):
            endpoint_host(endpoint)
        if not listen and not connect:
            raise ValueError("a Zenoh link needs a --listen or a --connect endpoint")
        super().__init__(master, **options)
        zenoh = import_zenoh()
        self.listen, self.connect = tuple(listen), tuple(connect)
        self._zenoh = zenoh.open(zenoh_config(listen, connect))
        ours, theirs = ("master", "slave") if master else ("slave", "master")
        self._publisher = self._zenoh.declare_publisher(
            f"{prefix}/{ours}",
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._subscriber = self._zenoh.declare_subscriber(
            f"{prefix}/{theirs}", zenoh.handlers.RingChannel(queue_size)
        )
        self._closed = False

    @classmethod
    def master_end(cls, **kwargs: Any) -> ZenohLink:
        return cls(True, **kwargs)

    @classmethod
    def slave_end(cls, **kwargs: Any) -> ZenohLink:
        return cls(False, **kwargs)

    @property
    def peer(self) -> str | None:
        return ZENOH_PEER if self.session is not None else None

    def close(self) -> None:
        """Undeclare and close the Zenoh session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._subscriber.undeclare()
        self._publisher.undeclare()
        self._zenoh.close()

    def __enter__(self) -> ZenohLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _receive(self) -> tuple[memoryview, object] | None:
        if self._closed:
            return None
        sample = self._subscriber.try_recv()
        if sample is None:
            return None
        return memoryview(sample.payload.to_bytes()), ZENOH_PEER

    def _transmit(self, data: bytes | bytearray | memoryview, peer: object) -> bool:
        if self._closed:
            return False
        try:
            self._publisher.put(bytes(data))
        except Exception:  # noqa: BLE001 — zenoh raises its own ZError
            return False
        return True

    def _default_peer(self) -> object:
        return ZENOH_PEER
