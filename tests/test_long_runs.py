"""Long runs: memory stays flat in the paced loops (real processes, real RSS), and SIGINT ends a run
cleanly with its outputs written for what was recorded (a real signal to a real process group, as a
Ctrl-C in the terminal sends it)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from sim.scenario import load_scenario
from wbc.bench.memory import children, measure
from wbc.record.log import read_log
from wbc.record.recorder import layout_path

TELEOP = [sys.executable, "-m", "wbc.cli"]
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


@pytest.mark.slow
def test_memory_stays_flat_over_a_paced_slave_and_master():
    """30 s of `teleop slave` + `teleop master`, RSS sampled every second: over the last 20 s each
    process grows by at most 200 kB. (Before the recording streamed, the slave grew 36–92 kB/s and the
    master 14–37 kB/s on this machine — 0.3–1.8 MB over such a window; flat now: 0 kB in 40 s.) Both
    record every cycle (the master with --out); both were stopped with SIGINT and wrote their logs."""
    result = measure("pair", seconds=30.0, warmup=10.0)
    by_name = {row["process"]: row for row in result["processes"]}
    for name in ("teleop slave", "teleop master"):
        row = by_name[name]
        assert row["samples"] >= 15, row
        assert row["growth_kb"] <= 200, row
    assert result["slave_cycles"] > 5000  # it ran, paced (a loaded machine slows it, never speeds it)
    assert result["packets_received"] > 0.9 * result["slave_cycles"] - 4000  # the master streamed
    # Both streamed their logs (compressed: the master's rows, its idle stylus, take ≈ 70 B each).
    assert result["log_mb"] > 1.0 and result["master_log_mb"] > 0.2
    assert result["master_cycles"] > 5000


def _wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_sigint_ends_a_paced_sim_and_writes_its_outputs(tmp_path):
    """A paced `teleop sim` of ten minutes, interrupted after a few seconds of running by SIGINT to its
    process group (the master process gets it too): exit 0, no traceback, every output written, the
    log holding every cycle the metrics count, the streaming file gone."""
    scenario = tmp_path / "long.json"
    scenario.write_text(json.dumps(load_scenario().to_dict() | {"duration": 600.0}))
    out = tmp_path / "run"
    sim = subprocess.Popen(
        [*TELEOP, "sim", "--scenario", str(scenario), "--out", str(out), "--quiet"],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        recording = out / "recording.f64"
        assert _wait_for(lambda: recording.exists() and recording.stat().st_size > 500_000, 120.0)
        assert children(sim.pid), "the master process runs"
        os.killpg(sim.pid, signal.SIGINT)
        stdout, stderr = sim.communicate(timeout=300)
    finally:
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGKILL)
    assert sim.returncode == 0, stderr
    assert "Traceback" not in stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopped_by_signal"] is True
    assert 500 < metrics["cycles"] < 600_000
    for name in ("log.mcap", "tracking.png", "joints.png", "forces.png", "cycle_times.png"):
        assert (out / name).stat().st_size > 0, name
    assert not recording.exists()
    signals, logged = read_log(out / "log.mcap")
    assert len(signals["t"]) == metrics["cycles"] == logged["cycles"]
    assert signals["loop_us"].shape == (metrics["cycles"], 1)
    assert f"{metrics['duration_s']:.1f} s" in stdout


@pytest.mark.slow
def test_sigint_on_the_fast_sim_writes_its_outputs(tmp_path):
    """The unpaced loop too: SIGINT to the process alone after it has recorded a while."""
    scenario = tmp_path / "long.json"
    scenario.write_text(json.dumps(load_scenario().to_dict() | {"duration": 3600.0}))
    out = tmp_path / "run"
    sim = subprocess.Popen(
        [*TELEOP, "sim", "--scenario", str(scenario), "--out", str(out), "--fast", "--quiet"],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        recording = out / "recording.f64"
        assert _wait_for(lambda: recording.exists() and recording.stat().st_size > 4_000_000, 120.0)
        width = json.loads(layout_path(recording).read_text())["width"]
        on_disk = recording.stat().st_size // (8 * width)  # rows recorded by the time of the signal
        sim.send_signal(signal.SIGINT)
        _, stderr = sim.communicate(timeout=300)
    finally:
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 0 and "Traceback" not in stderr, stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopped_by_signal"] is True and metrics["cycles"] >= on_disk > 3000  # none lost
    assert len(read_log(out / "log.mcap")[0]["t"]) == metrics["cycles"]
