"""Network impairments for the UDP link: one-way delay, jitter and loss on the sending side.

:class:`ImpairedLink` wraps one end of the link. Each message is encoded (and so time-stamped) when
``send`` is called, then dropped with probability ``loss`` or held for

    d = max(0, delay + j),   j ~ U(−jitter, +jitter)  or  j ~ N(0, jitter²)

and handed to the real UDP socket by the first ``pump(now)`` with ``now ≥ t_send + d``. ``send`` and
``poll`` pump, so a loop that sends or polls every cycle needs no thread; the release time is then
quantised to that cycle. With independent delays later packets may overtake earlier ones
(``reorder=True``, as on a real network); with ``reorder=False`` a packet never leaves before its
predecessor. The random stream is seeded, so a run is reproducible.

It wraps anything shaped like ``wbc.link.udp.UdpLink`` (``encode``, ``send_bytes``, ``poll``,
``take_control``, ``counters``, ``close``, ``clock``), without importing it (``sim`` sits below
``wbc``). A link with no session yet encodes nothing (``encode`` returns None): such a message never
enters the network, and ``send`` returns False.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol


class _EncodingLink(Protocol):
    clock: Callable[[], float]

    def encode(self, msg: Any) -> bytes | bytearray | memoryview | None: ...

    def take_control(self) -> Any | None: ...

    def send_bytes(self, data: bytes | bytearray | memoryview) -> bool: ...

    def poll(self) -> Any | None: ...

    @property
    def counters(self) -> Any: ...

    def close(self) -> None: ...


_JITTER_DISTRIBUTIONS = ("uniform", "normal")


@dataclass(frozen=True)
class NetworkConfig:
    """One-way impairments: ``delay_ms`` and ``jitter_ms`` (ms, ≥ 0), ``loss`` probability in [0, 1].

    ``jitter`` is "uniform" (±jitter_ms) or "normal" (standard deviation jitter_ms).
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    jitter: str = "uniform"
    reorder: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("delay_ms", "jitter_ms", "loss"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name}: must be a finite number, got {value!r}")
            if value < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {value!r}")
        if self.loss > 1.0:
            raise ValueError(f"loss: must be a probability in [0, 1], got {self.loss!r}")
        if self.jitter not in _JITTER_DISTRIBUTIONS:
            raise ValueError(f"jitter: must be one of {_JITTER_DISTRIBUTIONS}, got {self.jitter!r}")
        if not isinstance(self.reorder, bool):
            raise ValueError(f"reorder: must be a bool, got {self.reorder!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed: must be an int, got {self.seed!r}")

    @property
    def delay_s(self) -> float:
        return 1e-3 * self.delay_ms

    @property
    def jitter_s(self) -> float:
        return 1e-3 * self.jitter_ms


@dataclass
class ImpairmentCounters:
    """``offered`` = messages sent through the impairment = ``dropped + released + pending``."""

    offered: int = 0
    dropped: int = 0
    released: int = 0


class ImpairedLink:
    """``link`` with delay, jitter and loss applied to what it sends; receiving is untouched."""

    def __init__(self, link: _EncodingLink, config: NetworkConfig) -> None:
        if not isinstance(config, NetworkConfig):
            raise TypeError(f"config: expected NetworkConfig, got {type(config).__name__}")
        self.link = link
        self.config = config
        self.impairment = ImpairmentCounters()
        self._rng = random.Random(config.seed)
        self._queue: list[tuple[float, int, bytes]] = []
        self._pushed = 0
        self._last_due = -math.inf
        #: No delay, jitter or loss: every message goes out as it is sent (no copy, queue or draws).
        self._passthrough = config.delay_ms == 0.0 and config.jitter_ms == 0.0 and config.loss == 0.0

    @property
    def counters(self) -> Any:
        """The wrapped link's counters."""
        return self.link.counters

    @property
    def pending(self) -> int:
        """Packets held, waiting for their release time."""
        return len(self._queue)

    def send(self, msg: Any) -> bool:
        """Encode ``msg`` now; drop it or schedule it. True: the network took it (even if it loses it)."""
        if self._passthrough:
            data = self.link.encode(msg)
            if data is None:
                return False
            self.impairment.offered += 1
            self.link.send_bytes(data)
            self.impairment.released += 1
            return True
        encoded = self.link.encode(msg)
        if encoded is None:
            return False
        now = self.link.clock()  # after the stamp: the packet is never released before t_send + d
        data = bytes(encoded)
        self.impairment.offered += 1
        lost = self._rng.random() < self.config.loss
        delay = self._sample_delay()
        if lost:
            self.impairment.dropped += 1
        else:
            due = now + delay
            if not self.config.reorder:
                due = max(due, self._last_due)
                self._last_due = due
            heapq.heappush(self._queue, (due, self._pushed, data))
            self._pushed += 1
        self.pump(now)
        return True

    def pump(self, now: float) -> int:
        """Send every held packet due at or before ``now``, earliest first; return how many."""
        released = 0
        while self._queue and self._queue[0][0] <= now:
            _, _, data = heapq.heappop(self._queue)
            self.link.send_bytes(data)
            released += 1
        self.impairment.released += released
        return released

    def poll(self) -> Any | None:
        """Release what is due, then poll the wrapped link."""
        if self._queue:
            self.pump(self.link.clock())
        return self.link.poll()

    def take_control(self) -> Any | None:
        """The wrapped link's newest control message (receiving is untouched)."""
        return self.link.take_control()

    def close(self) -> None:
        """Close the wrapped link; held packets are discarded."""
        self._queue.clear()
        self.link.close()

    def _sample_delay(self) -> float:
        """max(0, delay + j) with j from the configured jitter distribution."""
        jitter = self.config.jitter_s
        if self.config.jitter == "uniform":
            j = self._rng.uniform(-jitter, jitter)
        else:
            j = self._rng.gauss(0.0, jitter)
        return max(0.0, self.config.delay_s + j)
