"""The example scripts run as a user would run them (a fresh interpreter, from the repository), so an
API change that breaks one fails here. Those that need hardware are run without it and must say
what is missing. Every example's imports are checked against the package's exports first (cheap);
the hand-built session runs its whole 18 s scenario, a long run of the slow set."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}

#: The runs each test reads: (script, arguments, environment changes).
RUNS = {
    "test_teleop_sim_assembles_and_runs_a_session": [("teleop_sim.py", (), {})],
    "test_custom_task_keeps_the_tool_vertical": [("custom_task.py", (), {})],
    "test_touch_to_hebi_without_an_arm_names_what_it_looked_for": [("touch_to_hebi.py", (), {})],
    "test_remote_master_without_a_key_or_peer_explains_itself": [
        ("remote_master.py", (), {}),
        ("remote_master.py", ("127.0.0.1:47000",), {"WBC_TELEOP_KEY": ""}),
    ],
}


@pytest.fixture(scope="module")
def started(request):
    """Every run the selected tests read, all started at once, each in a fresh interpreter: they are
    independent, and most of their time is an interpreter starting, a lookup waiting or the one long
    simulation, so together they take about as long as the longest. ``started(test)`` is the list of
    that test's finished runs (CompletedProcess)."""
    selected = {item.originalname for item in request.session.items if item.module is request.module}
    processes = {
        (name, k): subprocess.Popen(
            [sys.executable, str(EXAMPLES / script), *args],
            env={**ENV, **env},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, runs in RUNS.items()
        if name in selected
        for k, (script, args, env) in enumerate(runs)
    }

    def finished(name: str) -> list[subprocess.CompletedProcess]:
        done = []
        for k in range(len(RUNS[name])):
            process = processes[name, k]
            out, err = process.communicate(timeout=300)
            done.append(subprocess.CompletedProcess(process.args, process.returncode, out, err))
        return done

    yield finished
    for process in processes.values():
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.fixture
def runs(request, started) -> list[subprocess.CompletedProcess]:
    """This test's example runs, finished."""
    return started(request.node.originalname)


@pytest.mark.parametrize("script", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_every_example_compiles_and_imports_only_what_wbc_exports(script) -> None:
    """What an example takes from ``wbc`` is in its public API (``wbc.__all__``) and loads."""
    import wbc

    tree = ast.parse((EXAMPLES / script).read_text(), script)  # a syntax error fails here
    names = [
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module == "wbc"
        for alias in node.names
    ]
    assert names, f"{script} imports nothing from wbc"
    for name in names:
        assert name in wbc.__all__, f"{script} imports {name}, which wbc does not export"
        assert getattr(wbc, name) is not None


@pytest.mark.slow
def test_teleop_sim_assembles_and_runs_a_session(runs) -> None:
    """The example's own loop around the assembled slave is ``teleop sim --fast``'s session: the same
    cycles, engagements and peak contact force."""
    from sim.scenario import load_scenario
    from wbc.runtime.session import run_sim

    (done,) = runs
    assert done.returncode == 0, done.stderr
    assert "18000 cycles, 2 engagements" in done.stdout
    assert "0 rejected" in done.stdout
    metrics = run_sim(load_scenario(None), fast=True, progress=False).metrics
    assert f"peak contact force {metrics['max_contact_force_n']:.1f} N" in done.stdout


def test_custom_task_keeps_the_tool_vertical(runs) -> None:
    (done,) = runs
    assert done.returncode == 0, done.stderr
    without, with_task = (line for line in done.stdout.splitlines() if "worst tool tilt" in line)
    tilt = [float(line.split("worst tool tilt")[1].split("°")[0]) for line in (without, with_task)]
    assert tilt[1] < 0.1 < tilt[0]


def test_touch_to_hebi_without_an_arm_names_what_it_looked_for(runs) -> None:
    (done,) = runs
    assert done.returncode != 0
    assert "HebiUnavailableError" in done.stderr and "family 'Arm'" in done.stderr
    assert "J1_base" in done.stderr and "Modules visible: none" in done.stderr


def test_remote_master_without_a_key_or_peer_explains_itself(runs) -> None:
    no_peer, no_key = runs
    assert no_peer.returncode != 0 and "On the slave PC" in no_peer.stderr
    assert no_key.returncode != 0 and "set WBC_TELEOP_KEY" in no_key.stderr
