"""``teleop bench memory``: does memory stay flat over a long paced run?

Starts a real paced run in processes of its own on loopback — ``teleop slave`` + ``teleop master``
(the default; ``--run pair``) or one ``teleop sim`` with its master process (``--run sim``) — samples
each process's resident set (``VmRSS`` of ``/proc/<pid>/status``) every ``--interval`` seconds, and
reports, after the ``--warmup``, the least-squares slope (kB/s) and the growth (last − first sample)
of each, with the runs' own deadline misses and watchdog trips. The pair is stopped with SIGINT to both
at once (:func:`_stop`), so that neither half sees the other fall silent.

``teleop bench memory --seconds 600`` is the 10-minute soak of docs/recording.md.
Run as ``teleop bench memory [--seconds 60] [--warmup 15] [--run pair|sim] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.scenario import load_scenario
from wbc.timing.steal import steal_seconds, steal_since

TELEOP = [sys.executable, "-m", "wbc.cli"]
#: How long a stopped process may take to write its outputs (the log of a long run) before it is killed.
EXIT_TIMEOUT_S = 600.0


def rss_kb(pid: int) -> int | None:
    """The resident set of process ``pid`` in kB (None once it has ended)."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def children(pid: int) -> list[int]:
    """The direct children of ``pid`` (Linux ``/proc/<pid>/task/*/children``)."""
    found: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as listing:
                found.extend(int(p) for p in listing.read().split())
    except FileNotFoundError:
        pass
    return found


@dataclass
class MemoryTrace:
    """RSS samples (s since start, kB) of one process."""

    name: str
    times: list[float] = field(default_factory=list)
    rss: list[int] = field(default_factory=list)

    def after(self, warmup: float) -> tuple[np.ndarray, np.ndarray]:
        t, r = np.array(self.times), np.array(self.rss, dtype=float)
        keep = t >= warmup
        return t[keep], r[keep]

    def summary(self, warmup: float) -> dict[str, float | int | str | None]:
        t, r = self.after(warmup)
        slope = float(np.polyfit(t, r, 1)[0]) if len(t) >= 3 else None
        return {
            "process": self.name,
            "samples": int(len(t)),
            "rss_first_kb": int(r[0]) if len(r) else None,
            "rss_last_kb": int(r[-1]) if len(r) else None,
            "growth_kb": float(r[-1] - r[0]) if len(r) else None,
            "slope_kb_per_s": slope,
        }


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sample(traces: dict[int, MemoryTrace], start: float) -> None:
    now = time.monotonic() - start
    for pid, trace in traces.items():
        value = rss_kb(pid)
        if value is not None:
            trace.times.append(now)
            trace.rss.append(value)


def _stop(*processes: subprocess.Popen) -> list[int]:
    """SIGINT to all at once (each half stops within a cycle, so neither sees the other fall silent:
    the slave's watchdog would trip, the master would report a lost slave), then their exit codes."""
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    codes = []
    for process in processes:
        try:
            codes.append(process.wait(timeout=EXIT_TIMEOUT_S))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            codes.append(-9)
    return codes


def run_pair(seconds: float, interval: float, work: Path) -> dict:
    """``teleop slave`` + ``teleop master --device sim`` for ``seconds``; see the module docstring."""
    port = _free_port()
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = work / "slave"
    slave = subprocess.Popen(
        [*TELEOP, "slave", "--listen", f"127.0.0.1:{port}", "--out", str(out)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    master = None
    try:
        time.sleep(3.0)  # the slave builds its model and world
        master = subprocess.Popen(
            [
                *TELEOP,
                "master",
                "--device",
                "sim",
                "--to",
                f"127.0.0.1:{port}",
                "--duration",
                f"{seconds + 60}",
                "--out",
                str(work / "master"),
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        traces = {slave.pid: MemoryTrace("teleop slave"), master.pid: MemoryTrace("teleop master")}
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            _sample(traces, start)
            for name, process in (("slave", slave), ("master", master)):
                if process.poll() is not None:
                    output = process.communicate()
                    raise RuntimeError(
                        f"teleop {name} ended after {time.monotonic() - start:.1f} s of {seconds:.0f} s "
                        f"(exit {process.returncode}):\n{output[0] or ''}\n{output[1] or ''}"
                    )
            time.sleep(interval)
        slave_code, master_code = _stop(slave, master)
        master_out, master_err = master.communicate()
    finally:
        for process in (slave, master):
            if process is not None and process.poll() is None:
                process.kill()
    if slave_code != 0 or master_code != 0:
        raise RuntimeError(
            f"slave exited {slave_code}, master {master_code}:\n{slave.stderr.read()}\n{master_err}"
        )
    metrics = json.loads((out / "metrics.json").read_text())
    master_result = json.loads(master_out)
    return {
        "traces": list(traces.values()),
        "watchdog_trips": metrics["watchdog_trips"],
        "slave_deadline_misses": metrics["deadline_misses"],
        "slave_cycles": metrics["cycles"],
        "master_deadline_misses": master_result["deadline_misses"],
        "packets_received": metrics["packets_received"],
        "packets_sent": master_result["link"]["sent"],
        "recorder_forced_flushes": metrics.get("recorder_forced_flushes"),
        "log_mb": _size_mb(out / "log.mcap"),
        "master_cycles": master_result.get("cycles"),
        "master_log_mb": _size_mb(work / "master" / "log.mcap"),
    }


def _size_mb(path: Path) -> float | None:
    return path.stat().st_size / 1e6 if path.exists() else None


def run_sim_process(seconds: float, interval: float, work: Path) -> dict:
    """One paced ``teleop sim`` of the default scenario stretched to ``seconds``, stopped at the end
    of its duration; its master process is sampled too."""
    scenario = load_scenario().to_dict() | {"duration": seconds + 30.0}
    path = work / "scenario.json"
    path.write_text(json.dumps(scenario))
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    sim = subprocess.Popen(
        [*TELEOP, "sim", "--scenario", str(path), "--out", str(work / "sim"), "--quiet"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        traces = {sim.pid: MemoryTrace("teleop sim")}
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            for child in children(sim.pid):
                traces.setdefault(child, MemoryTrace("master process"))
            _sample(traces, start)
            time.sleep(interval)
        code = _stop(sim)
    finally:
        if sim.poll() is None:
            sim.kill()
    if code != 0:
        raise RuntimeError(f"teleop sim exited {code}:\n{sim.stderr.read()}")
    metrics = json.loads((work / "sim" / "metrics.json").read_text())
    return {
        "traces": list(traces.values()),
        "watchdog_trips": metrics["watchdog_trips"],
        "slave_deadline_misses": metrics["deadline_misses"],
        "slave_cycles": metrics["cycles"],
        "recorder_forced_flushes": metrics.get("recorder_forced_flushes"),
        "log_mb": (work / "sim" / "log.mcap").stat().st_size / 1e6,
    }


def measure(run: str, seconds: float, warmup: float, interval: float = 1.0) -> dict:
    """Run ``run`` (``pair`` or ``sim``) and summarise its memory after ``warmup``, with the machine's
    load beside it: the 1-minute load average at the start and the end (2 cores here: above 2, the
    paced loops share their cores) and the hypervisor's steal time over the run."""
    if not 0 <= warmup < seconds:
        raise ValueError(f"need 0 ≤ warmup < seconds, got warmup {warmup}, seconds {seconds}")
    load_start, steal_before = os.getloadavg()[0], steal_seconds()
    with tempfile.TemporaryDirectory(prefix="wbc-bench-memory-") as folder:
        result = (run_pair if run == "pair" else run_sim_process)(seconds, interval, Path(folder))
    result["processes"] = [trace.summary(warmup) for trace in result.pop("traces")]
    machine = {"load_average_start": load_start, "load_average_end": os.getloadavg()[0]}
    machine["steal_s"] = steal_since(steal_before)
    return {"run": run, "seconds": seconds, "warmup_s": warmup, **result, **machine}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="teleop bench memory", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="paced run length (default 60 s)")
    parser.add_argument("--warmup", type=float, default=15.0, help="samples before this are left out (s)")
    parser.add_argument("--interval", type=float, default=1.0, help="sampling interval (default 1 s)")
    parser.add_argument("--run", choices=("pair", "sim"), default="pair", help="slave+master, or teleop sim")
    parser.add_argument("--json", type=Path, help="also write the result as JSON here")
    args = parser.parse_args(argv)
    result = measure(args.run, args.seconds, args.warmup, args.interval)
    print(f"memory over a {args.seconds:.0f} s paced run ({args.run}), after {args.warmup:.0f} s of warm-up:")
    print(f"{'process':<16s}{'RSS first kB':>14s}{'RSS last kB':>13s}{'growth kB':>11s}{'slope kB/s':>12s}")
    for row in result["processes"]:
        slope = "n/a" if row["slope_kb_per_s"] is None else f"{row['slope_kb_per_s']:.2f}"
        print(
            f"{row['process']:<16s}{row['rss_first_kb']:>14}{row['rss_last_kb']:>13}"
            f"{row['growth_kb']:>11.0f}{slope:>12s}"
        )
    others = {k: v for k, v in result.items() if k not in ("processes", "run", "seconds", "warmup_s")}
    for key, value in others.items():
        print(f"  {key:<26s} {value:.1f}" if isinstance(value, float) else f"  {key:<26s} {value}")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
