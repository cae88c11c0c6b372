"""Ending a run on SIGINT/SIGTERM: the handler only sets a flag, the loop polls it once per cycle and
ends cleanly, so what was recorded is written (no KeyboardInterrupt inside a cycle, no traceback)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """Set by SIGINT/SIGTERM (:func:`stop_on_signals`); ``requested`` is what the loops poll, and
    ``signal`` the number of the first signal that arrived (None before)."""

    def __init__(self) -> None:
        self.requested = False
        self.signal: int | None = None

    def __call__(self, signum: int, frame: object) -> None:
        if self.signal is None:
            self.signal = signum
        self.requested = True


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """Install the flag as the SIGINT/SIGTERM handler for the block (main thread only; elsewhere the
    flag is returned unset and the handlers are left alone), then restore the previous handlers."""
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.signal(sig, stop) for sig in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
