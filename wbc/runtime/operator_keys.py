"""Keys on the master's terminal while a session runs: force feedback on/off and the force scale.

    f        force feedback on/off
    + or =   force scale × SCALE_STEP
    -        force scale ÷ SCALE_STEP

Only when standard input is a terminal: it is put in cbreak mode (keys arrive one by one, unechoed,
Ctrl-C still a signal) and restored on exit. Reading never blocks (``select`` with a zero timeout).
"""

from __future__ import annotations

import os
import select
import sys
import termios
import tty
from collections.abc import Iterator
from contextlib import contextmanager

#: Factor of one scale step.
SCALE_STEP = 1.25
HELP = "keys: f = force feedback on/off, + / - = force scale up / down"


class TerminalKeys:
    """Non-blocking reads of single keys from a terminal in cbreak mode (see :func:`terminal_keys`)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def read(self) -> str:
        """The keys typed since the last read ('' when none)."""
        if not select.select([self.fd], [], [], 0.0)[0]:
            return ""
        try:
            return os.read(self.fd, 64).decode(errors="ignore")
        except OSError:
            return ""


@contextmanager
def terminal_keys() -> Iterator[TerminalKeys | None]:
    """A :class:`TerminalKeys` while stdin is a terminal (restored afterwards), else None."""
    try:
        fd = sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):
        yield None
        return
    if not os.isatty(fd):
        yield None
        return
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield TerminalKeys(fd)
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def apply_key(key: str, scale: float, force_feedback: bool) -> tuple[float, bool] | None:
    """The (scale, feedback on) a key asks for, from the slave's current ones; None for other keys."""
    if key == "f":
        return scale, not force_feedback
    if key and key in "+=":
        return scale * SCALE_STEP, force_feedback
    if key == "-":
        return scale / SCALE_STEP, force_feedback
    return None
