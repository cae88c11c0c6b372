"""Ending a run on SIGINT/SIGTERM: the handler only sets a flag, the loop polls it once per cycle and
ends cleanly, so what was recorded is written (no KeyboardInterrupt inside a cycle, no traceback)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """Set by SIGINT/SIGTERM once :meth:`install`\\ ed; ``requested`` is what the loops poll, and
    ``signal`` the number of the first signal that arrived (None before)."""

    def __init__(self) -> None:
        self.requested = False
        self.signal: int | None = None
        self._previous: dict[int, object] = {}

    def __call__(self, signum: int, frame: object) -> None:
        if self.signal is None:
            self.signal = signum
        self.requested = True

    def install(self) -> StopRequest:
        """Become the SIGINT/SIGTERM handler (main thread only; elsewhere nothing changes)."""
        if threading.current_thread() is threading.main_thread():
            self._previous = {sig: signal.signal(sig, self) for sig in STOP_SIGNALS}
        return self

    def restore(self) -> None:
        """Put the previous handlers back (idempotent)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """A :class:`StopRequest` installed for the block."""
    stop = StopRequest().install()
    try:
        yield stop
    finally:
        stop.restore()
