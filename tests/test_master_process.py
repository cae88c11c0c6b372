"""A simulated master that fails in its process (issue 19, part 4): the parent says it in one line,
through the command line's error base (``teleop: error: …``, status 1), not with a bare RuntimeError's
traceback; the child's traceback stays for ``teleop --debug``."""

from __future__ import annotations

import socket

import pytest

from robots.errors import TeleopError
from sim.network import NetworkConfig
from wbc.control.settings import ControllerSettings
from wbc.runtime.master_station import MasterJob, MasterProcess


def test_a_failed_master_process_is_one_line_of_the_error_base():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    job = MasterJob((), ("127.0.0.1", port), ControllerSettings(), NetworkConfig(), 0.05, 10)  # no waypoints
    with pytest.raises(TeleopError) as failed:
        MasterProcess(job)
    message = str(failed.value)
    assert "\n" not in message and message.startswith("the master process failed: ")
    assert "at least one waypoint" in message
    assert any("Traceback" in note for note in failed.value.__notes__)  # for --debug
