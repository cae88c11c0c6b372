"""Helpers shared by the link tests: opening a session between two real link ends."""

from __future__ import annotations

import time


def handshake(master, slave, timeout: float = 2.0) -> None:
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
