"""The errors the package raises on purpose, one base class and three kinds.

Each carries a message meant for the user, one line naming the field, the file or the device, so
the ``teleop`` command prints it as ``teleop: error: …`` without a traceback (``--debug`` shows
one): :class:`ConfigurationError` — bad input, exit status 2 — and :class:`DeviceUnavailableError`
and :class:`LinkError` — a failure at run time, status 1. They subclass ``ValueError`` or
``RuntimeError`` as well, so code that catches those goes on working.
"""

from __future__ import annotations


class TeleopError(Exception):
    """Base of every error raised on purpose; its message is one line for the user."""


class ConfigurationError(TeleopError, ValueError):
    """Bad input: a scenario, a setting, an option, a key, a log or a dataset the program refuses."""


class DeviceUnavailableError(TeleopError, RuntimeError):
    """A device or a part the run needs is not there or stopped answering (an arm, a Touch, a viewer)."""


class LinkError(TeleopError, RuntimeError):
    """The master–slave session failed while running (the peer lost, the loop failed)."""
