"""The link over Zenoh (eclipse-zenoh, peer mode, TCP on loopback): the same sessions as over UDP, and
a two-process session that drives the MuJoCo arm."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("zenoh")

from robots.interfaces import BUTTON_CLUTCH, MasterSample  # noqa: E402
from wbc.link.packets import RejectReason, SlaveFeedback  # noqa: E402
from wbc.link.zenoh_link import ZenohLink, endpoint_host  # noqa: E402

KEY = b"0123456789abcdef-shared-key"
TELEOP = [sys.executable, "-m", "wbc.cli"]


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pair(key: bytes | None, prefix: str = "wbc-teleop/test", **options):
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    slave = ZenohLink.slave_end(listen=[endpoint], key=key, prefix=prefix, **options)
    master = ZenohLink.master_end(connect=[endpoint], key=key, prefix=prefix, **options)
    return master, slave


def _until(condition, step, timeout: float = 30.0) -> None:
    """Run ``step`` until ``condition`` holds; ``timeout`` (s) only bounds a hang."""
    deadline = time.monotonic() + timeout
    while not condition():
        step()
        assert time.monotonic() < deadline, "timed out"
        time.sleep(1e-3)


@pytest.mark.parametrize("key", [None, KEY])
def test_a_session_opens_and_carries_both_ways_over_zenoh(key):
    master, slave = _pair(key)
    with master, slave:
        _until(lambda: master.session is not None, lambda: (master.poll(), slave.poll()))
        got = []

        def exchange():
            sample = MasterSample(buttons=BUTTON_CLUTCH)
            sample.position[:] = [0.01, 0.02, 0.03]
            master.send(sample)
            msg = slave.poll()
            if msg is not None:
                got.append(msg.position.tolist())
                slave.send(SlaveFeedback(status=1))
            master.poll()

        _until(lambda: len(got) >= 20, exchange)
        assert got[-1] == [0.01, 0.02, 0.03] and slave.peer == "zenoh"
        assert slave.counters.sessions == 1 and slave.counters.rejected_total == 0
        assert master.counters.accepted > 0 and master.rtt > 0


def test_a_master_with_another_key_gets_no_session_over_zenoh():
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    slave = ZenohLink.slave_end(listen=[endpoint], key=KEY, prefix="wbc-teleop/keys")
    master = ZenohLink.master_end(
        connect=[endpoint], key=b"fedcba9876543210-other-key!", prefix="wbc-teleop/keys"
    )
    with master, slave:
        _until(lambda: slave.counters.rejected[RejectReason.AUTH] >= 2, lambda: (master.poll(), slave.poll()))
        assert master.session is None and slave.session is None and slave.pending is None


def test_a_second_master_cannot_take_a_live_session_over_zenoh():
    """Zenoh gives no addresses to pin: a second master (with the key) saying HELLO while the first one
    streams is answered with nothing (``busy``), for as long as 10 of its HELLOs take to be refused."""
    master, slave = _pair(KEY, prefix="wbc-teleop/busy")
    endpoint = slave.listen[0]
    second = ZenohLink.master_end(connect=[endpoint], key=KEY, prefix="wbc-teleop/busy")
    with master, slave, second:
        # The first master's session is confirmed (its first keyed packet) before the second says HELLO:
        # until then the slave's session is only pending and either master may win it (wbc.link.endpoint).
        def confirm() -> None:
            master.poll()
            if master.session is not None:
                master.send(MasterSample())
            slave.poll()

        _until(lambda: slave.session is not None, confirm)

        def stream() -> None:
            master.send(MasterSample())
            second.poll()
            if slave.poll() is not None:
                slave.send(SlaveFeedback())
            master.poll()
            assert second.session is None

        _until(lambda: slave.counters.rejected[RejectReason.BUSY] >= 10, stream, timeout=60.0)
        assert second.session is None and slave.counters.sessions == 1


def test_zenoh_endpoints_are_parsed_or_refused():
    assert endpoint_host("tcp/127.0.0.1:7447") == "127.0.0.1"
    assert endpoint_host("udp/[::1]:7447") == "::1"
    for bad in ("127.0.0.1:7447", "tcp/127.0.0.1", "tcp/:7447"):
        with pytest.raises(ValueError, match="Zenoh endpoint"):
            endpoint_host(bad)
    with pytest.raises(ValueError, match="--listen or a --connect"):
        ZenohLink.slave_end()


@pytest.mark.slow
def test_two_processes_drive_the_arm_over_zenoh(tmp_path):
    """``teleop slave --link zenoh`` and ``teleop master --link zenoh`` on loopback, keyed: the simulated
    Touch's script engages the clutch and the MuJoCo arm's tool travels."""
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WBC_TELEOP_KEY": KEY.decode()}
    out, err_path = tmp_path / "slave", tmp_path / "slave.err"
    with err_path.open("w") as err:
        slave = subprocess.Popen(
            [
                *TELEOP,
                "slave",
                "--link",
                "zenoh",
                "--listen",
                endpoint,
                "--out",
                str(out),
                "--duration",
                "60",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
    master = None
    try:
        master = subprocess.run(
            [*TELEOP, "master", "--link", "zenoh", "--connect", endpoint, "--duration", "5"],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert master.returncode == 0, master.stderr
        slave.send_signal(signal.SIGINT)
        slave.communicate(timeout=30)
        assert slave.returncode == 0, err_path.read_text()
    finally:
        if slave.poll() is None:
            slave.kill()
    metrics = json.loads((out / "metrics.json").read_text())
    counters = json.loads(master.stdout)["link"]
    assert metrics["link"] == "zenoh" and metrics["sessions"] == 1
    # The tool moved and both ends streamed; how far and how fast is the machine's load's business
    # (the master's script moves the tool ≈ 200 mm in its 5 s at full speed).
    assert metrics["engagements"] >= 1 and metrics["tool_travel_mm"] > 2.0
    assert metrics["packets_accepted"] > 200 and counters["accepted"] > 200
    assert set(metrics["rejected_by_reason"]) <= {"stale"}  # a stall of this machine, nothing else
    assert "session 1 open, with the master at zenoh" in err_path.read_text()
