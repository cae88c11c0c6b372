"""The live view as an attacker or an accident meets it (issue 19, part 3, rows 4 and 8): its process
killed mid-run, its servers reached from another host, its memory with no browser attached."""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from robots import a2085  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402
from wbc.record import live  # noqa: E402
from wbc.record.live import LIVE_SIGNALS, LiveScene, LiveStream  # noqa: E402

SCENE = LiveScene(urdf=a2085.URDF_PATH, joint_names=a2085.JOINT_NAMES)


def _stream(**options) -> tuple[LiveStream, dict[str, np.ndarray]]:
    signals = {name: np.zeros(width) for name, width in LIVE_SIGNALS.items()}
    return LiveStream(SCENE, signals, 1e-3, **options), signals


def _tick(stream: LiveStream, cycles: int, start: int = 0) -> None:
    for k in range(start, start + cycles):
        stream.tick(k * 1e-3)


def test_a_killed_live_process_is_said_once_and_the_stream_goes_on_without_it(capfd):
    """Row 4: the live process is killed mid-run. Ticks go on (publishing nothing more), the loop's
    side says so in one line within a second of frames, and close reports None without raising."""
    stream, _ = _stream()
    try:
        _tick(stream, 1000)  # 50 frames, shown
        stream._process.kill()
        stream._process.wait()
        _tick(stream, 2000, start=1000)
        assert stream.lost and stream.frames == 50
    finally:
        report = stream.close()
    assert report is None
    lines = [line for line in capfd.readouterr().err.splitlines() if line.startswith("teleop:")]
    assert lines == [
        "teleop: warning: live view: the live process ended (status -9); the session goes on without it"
    ]


def _listeners(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on ``port`` (/proc/net/tcp, tcp6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.rsplit(":", 1)
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux's /proc/net/tcp")
def test_the_viewer_and_its_stream_are_served_on_loopback_only():
    """Row 8: the web viewer's server listened on 0.0.0.0. Both servers now bind 127.0.0.1 (0100007F
    in /proc/net/tcp) unless asked, and the page's address says so."""
    stream, _ = _stream()
    try:
        web, grpc = (
            int(p)
            for p in re.fullmatch(
                r"http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)%2Fproxy",
                stream.url,
            ).groups()
        )
        assert _listeners(web) == {"0100007F"}
        assert _listeners(grpc) == {"0100007F"}
    finally:
        stream.close()


def test_the_stream_server_holds_to_a_memory_bound(capfd):
    """Row 8: with no browser attached the live process grew with the run (the gRPC server kept the
    whole stream for a late viewer, up to Rerun's default 1 GiB). It keeps at most its bound — finite by
    default — dropping the oldest: with a bound of 1 KiB the server reports it is at it at once."""
    assert live.SERVER_MEMORY_LIMIT.endswith("MiB") and 0 < int(live.SERVER_MEMORY_LIMIT[:-3]) <= 256
    stream, signals = _stream(server_memory_limit="1KiB")
    try:
        for k in range(4000):
            signals["q"][:] = np.sin(k * 1e-3 + np.arange(6))
            stream.tick(k * 1e-3)
    finally:
        report = stream.close()
    assert report is not None and report.frames == 200
    assert "more memory than the given memory limit (1.0 KiB)" in capfd.readouterr().err


@pytest.mark.slow
def test_teleop_sim_live_writes_everything_when_the_live_process_is_killed(tmp_path, monkeypatch, capfd):
    """Row 4 through ``teleop sim --live`` (unpaced): the live process is killed at the 100th frame;
    the run ends normally with every output written, and says once that it lost the view."""
    from wbc.runtime.live_view import LiveOptions
    from wbc.runtime.session import run_sim

    tick = LiveStream.tick

    def killing_tick(self, t):
        if self.frames == 100 and self._process.poll() is None:
            self._process.kill()
            self._process.wait()
        tick(self, t)

    monkeypatch.setattr(LiveStream, "tick", killing_tick)
    scenario = dataclasses.replace(load_scenario(None), duration=4.0)
    out = tmp_path / "out"
    run = run_sim(scenario, out, fast=True, progress=False, live=LiveOptions(announce=lambda url: None))
    assert run.metrics["live_frames"] == 100 and run.metrics["live_dropped"] is None
    for name in ("metrics.json", "log.mcap", "tracking.png", "joints.png", "forces.png", "cycle_times.png"):
        assert (out / name).stat().st_size > 0, name
    assert len(run.signals["t"]) == 4000
    warnings = [line for line in capfd.readouterr().err.splitlines() if "live view" in line]
    assert warnings == [
        "teleop: warning: live view: the live process ended (status -9); the session goes on without it"
    ]
