"""Record a set of ``teleop`` runs, and compare two such sets: is the behaviour the same?

A restructure that should change nothing (docs/architecture.md, "One assembly of the slave") is shown
to change nothing by running the same commands on the code before and after it::

    python docs/same_runs.py record /tmp/before           # on the old tree
    python docs/same_runs.py record /tmp/after            # on the new one
    python docs/same_runs.py compare /tmp/before /tmp/after

``record`` runs, each into a folder of its own: ``teleop sim --fast`` on every packaged scenario, the
press of ``press_hold.json`` over a delayed link (50 ms each way, 5 ms jitter), a replay of that press
on the MuJoCo arm (``teleop replay --to mujoco --fast``), a dataset of the press, a short paced
``teleop sim``, and ``teleop slave`` with ``teleop master`` over loopback UDP for a few seconds.
``compare`` holds every ``metrics.json`` and every MCAP log (``log.mcap``, ``replay_mujoco.mcap``: each
signal, and the ``/metrics`` message) of one set to the other's: the same keys in the same order, and
the same values bit for bit, except what measures the machine (compute times, the wall clock,
deadlines, the paced runs' timing-driven signals), whose names and order alone are compared. A
dataset's data tables are compared the same way. It prints every difference and exits 1 if any.

The runs use the interpreter this script runs under; set ``PYTHONPATH`` to the tree to run.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "sim" / "scenarios"
TEL = ["-c", "import sys; from wbc.cli import main; sys.exit(main(sys.argv[1:]))"]

#: Metrics that measure the machine, not the behaviour: compared by name and position only.
TIMING_METRICS = {
    "cycle_median_us",
    "cycle_p99_us",
    "cycle_max_us",
    "cycle_overruns",
    "loop_median_us",
    "loop_p99_us",
    "loop_max_us",
    "loop_stalls",
    "link_median_us",
    "link_p99_us",
    "link_max_us",
    "deadline_misses",
    "master_late_cycles",
    "wall_time_s",
    "steal_s",
    "duration_s",
    "recorder_forced_flushes",
    "stage_median_us",
    "stage_p99_us",
}
#: Signals that measure the machine (compute times), in every run.
TIMING_SIGNALS = {"cycle_us", "stage_us", "link_us", "loop_us", "elapsed"}
#: Metrics that name the run's own files.
PATHS = {"log", "replay_log", "dataset"}
#: Runs whose values are not reproducible, so that only names, widths and order are compared: those on
#: the real clock, and the delayed press: its link releases a held packet into the loopback socket right
#: before the other end reads it, and whether the kernel has delivered it by then is a race (two runs of
#: one tree differ from the cycle of the first such packet on).
UNREPEATABLE = {"paced_sim", "slave", "master", "delayed"}


def teleop(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *TEL, *args], check=True, capture_output=True, text=True, **kwargs)


def record(out: Path) -> None:
    """Every run of the module docstring into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    for scenario in sorted(SCENARIOS.glob("*.json")):
        teleop("sim", "--fast", "--quiet", "--scenario", str(scenario), "--out", str(out / scenario.stem))
    press = json.loads((SCENARIOS / "press_hold.json").read_text())
    delayed = out / "delayed_press.json"
    delayed.write_text(json.dumps({**press, "network": {"delay_ms": 50, "jitter_ms": 5}}))
    teleop("sim", "--fast", "--quiet", "--scenario", str(delayed), "--out", str(out / "delayed"))
    log = str(out / "press_hold" / "log.mcap")
    teleop("replay", log, "--to", "mujoco", "--fast", "--out", str(out / "replay"))
    press_hold, dataset = str(SCENARIOS / "press_hold.json"), str(out / "dataset")
    teleop("sim", "--fast", "--quiet", "--scenario", press_hold, "--out", str(out / "dataset_run"),
           "--dataset", dataset, "--task", "press")  # fmt: skip
    short = out / "short.json"
    short.write_text(json.dumps({**press, "duration": 2.0}))
    teleop("sim", "--quiet", "--scenario", str(short), "--out", str(out / "paced_sim"))
    address = "127.0.0.1:47123"
    env = {**os.environ, "WBC_TELEOP_KEY": "0123456789abcdef-same-runs"}
    slave = subprocess.Popen(
        [sys.executable, *TEL, "slave", "--backend", "mujoco", "--listen", address, "--duration", "4",
         "--scenario", str(short), "--out", str(out / "slave")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(1.5)  # the slave's imports and model before the master's first HELLO
    teleop("master", "--device", "sim", "--to", address, "--duration", "2", "--scenario", str(short),
           "--out", str(out / "master"), env=env)  # fmt: skip
    slave.communicate(timeout=60)
    if slave.returncode:
        raise SystemExit(f"teleop slave failed ({slave.returncode})")


def _metrics_differences(name: str, a: dict, b: dict, unrepeatable: bool) -> list[str]:
    found = []
    if list(a) != list(b):
        found.append(f"{name}: keys differ: {list(a)} vs {list(b)}")
    for key in a.keys() & b.keys():
        if key in TIMING_METRICS or key in PATHS or unrepeatable:
            continue
        if not _same(a[key], b[key]):
            found.append(f"{name}: {key}: {a[key]!r} vs {b[key]!r}")
    return found


def _same(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    if isinstance(x, dict) and isinstance(y, dict):
        return list(x) == list(y) and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, list) and isinstance(y, list):
        return len(x) == len(y) and all(_same(u, v) for u, v in zip(x, y, strict=True))
    return type(x) is type(y) and x == y


def _signal_differences(name: str, a: dict, b: dict, unrepeatable: bool) -> list[str]:
    found = []
    if list(a) != list(b):
        found.append(f"{name}: signals differ: {list(a)} vs {list(b)}")
    for key in a.keys() & b.keys():
        x, y = np.asarray(a[key]), np.asarray(b[key])
        if x.shape[1:] != y.shape[1:]:
            found.append(f"{name}: {key}: width {x.shape[1:]} vs {y.shape[1:]}")
        elif key in TIMING_SIGNALS or unrepeatable:
            continue
        elif x.shape != y.shape:
            found.append(f"{name}: {key}: shape {x.shape} vs {y.shape}")
        elif not np.array_equal(x, y, equal_nan=True):
            rows = np.flatnonzero(np.any((x != y) & ~(np.isnan(x) & np.isnan(y)), axis=1))
            worst = float(np.nanmax(np.abs(x - y)))
            found.append(f"{name}: {key}: {len(rows)} rows differ from row {rows[0]}, by at most {worst:.3g}")
    return found


def compare(before: Path, after: Path) -> list[str]:
    """Every difference between the two sets of runs (module docstring)."""
    from wbc.record.log import read_log

    found = []
    compared = {"metrics": 0, "logs": 0, "signals": 0, "tables": 0}
    for path in sorted(before.rglob("*")):
        relative = path.relative_to(before)
        other = after / relative
        run = relative.parts[0]
        unrepeatable = run in UNREPEATABLE
        if path.name == "metrics.json":
            if not other.exists():
                found.append(f"{relative}: missing after")
                continue
            found += _metrics_differences(str(relative), json.loads(path.read_text()),
                                          json.loads(other.read_text()), unrepeatable)  # fmt: skip
            compared["metrics"] += 1
        elif path.suffix == ".mcap":
            if not other.exists():
                found.append(f"{relative}: missing after")
                continue
            (sa, ma), (sb, mb) = read_log(path), read_log(other)
            found += _signal_differences(str(relative), sa, sb, unrepeatable)
            found += _metrics_differences(f"{relative} /metrics", ma, mb, unrepeatable)
            compared["logs"] += 1
            compared["signals"] += len(sa)
        elif path.suffix == ".parquet" and "data" in relative.parts:
            import pyarrow.parquet as pq

            ta, tb = pq.read_table(path), pq.read_table(other)
            if ta.column_names != tb.column_names or not ta.equals(tb):
                found.append(f"{relative}: the data tables differ")
            compared["tables"] += 1
    print(", ".join(f"{n} {what}" for what, n in compared.items()), "compared")
    return found


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "record":
        record(Path(argv[1]))
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        found = compare(Path(argv[1]), Path(argv[2]))
        print("\n".join(found) if found else "the same: every metric and signal but the machine's timing")
        return 1 if found else 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
