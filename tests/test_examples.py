"""The example scripts run as a user would run them (a fresh interpreter, from the repository), so an
API change that breaks one fails here. Those that need hardware are run without it and must say
what is missing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run_example(name: str, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, str(EXAMPLES / name), *args]
    return subprocess.run(command, env=env or ENV, capture_output=True, text=True, timeout=300)


def test_teleop_sim_assembles_and_runs_a_session() -> None:
    done = run_example("teleop_sim.py")
    assert done.returncode == 0, done.stderr
    assert "18000 cycles, 2 engagements" in done.stdout
    assert "0 rejected" in done.stdout


def test_custom_task_keeps_the_tool_vertical() -> None:
    done = run_example("custom_task.py")
    assert done.returncode == 0, done.stderr
    without, with_task = (line for line in done.stdout.splitlines() if "worst tool tilt" in line)
    tilt = [float(line.split("worst tool tilt")[1].split("°")[0]) for line in (without, with_task)]
    assert tilt[1] < 0.1 < tilt[0]


def test_touch_to_hebi_without_an_arm_names_what_it_looked_for() -> None:
    done = run_example("touch_to_hebi.py")
    assert done.returncode != 0
    assert "HebiUnavailableError" in done.stderr and "family 'Arm'" in done.stderr
    assert "J1_base" in done.stderr and "Modules visible: none" in done.stderr


def test_remote_master_without_a_key_or_peer_explains_itself() -> None:
    no_peer = run_example("remote_master.py")
    assert no_peer.returncode != 0 and "On the slave PC" in no_peer.stderr
    no_key = run_example("remote_master.py", "127.0.0.1:47000", env={**ENV, "WBC_TELEOP_KEY": ""})
    assert no_key.returncode != 0 and "set WBC_TELEOP_KEY" in no_key.stderr
