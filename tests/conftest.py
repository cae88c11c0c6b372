"""Fixtures the test files share."""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator

import pytest
from _cli import Finished, run_teleop


@pytest.fixture
def teleop(monkeypatch: pytest.MonkeyPatch) -> Callable[..., Finished]:
    """``teleop(*argv, env={...})`` runs ``teleop ARGV…`` in this process (tests/_cli.py) and returns a
    :class:`Finished`: exit status, stdout, stderr. ``$WBC_TELEOP_KEY`` is unset unless ``env`` sets
    it; ``env`` stays set for the rest of the test."""
    monkeypatch.delenv("WBC_TELEOP_KEY", raising=False)

    def run(*argv: object, env: dict[str, str] | None = None) -> Finished:
        for name, value in (env or {}).items():
            monkeypatch.setenv(name, value)
        return run_teleop(*argv)

    return run


@pytest.fixture
def raw() -> Iterator[socket.socket]:
    """A plain UDP socket on loopback, another address than any link end's: to throw arbitrary datagrams
    at a link, as any local process can."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()
