"""``teleop bench cycle``: the whole control cycle (retarget + IK + ruckig + torque layer + force
reflection) timed inside a real-time paced session of the default scenario, per stage, with the
achieved loop rate and the deadline misses; then, for the same time each, the machine's own floors:
loops paced the same way whose only work is the session's median work, spent spinning on the clock
(misses when the machine takes the core away) or on fixed float work (misses also when the core runs
slower than it did a moment before) — wbc/bench/machine_floor.py.

``--compare REV`` builds another revision's kernels in a temporary tree and interleaves the two benches in
one run, ``--rounds`` times each (wbc/bench/compare.py).

Run as ``teleop bench cycle [--seconds 10] [--json FILE] [--compare REV [--rounds 3]]`` or
``python -m wbc.bench.cycle``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from sim.scenario import load_scenario
from wbc.bench.compare import compare
from wbc.bench.machine_floor import FLOOR_KINDS, run_floor
from wbc.control.controller import STAGES
from wbc.runtime.session import run_sim
from wbc.timing.steal import steal_seconds, steal_since


def _row(name: str, values: np.ndarray) -> dict[str, float | str]:
    return {
        "stage": name,
        "median_us": float(np.median(values)),
        "p99_us": float(np.percentile(values, 99)),
        "max_us": float(np.max(values)),
    }


def _seconds(value: float | None) -> str:
    return "unknown" if value is None else f"{value:.2f} s"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="teleop bench cycle", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="paced run length (default 10 s)")
    parser.add_argument("--scenario", type=Path, help="scenario JSON (default: the packaged default)")
    parser.add_argument("--json", type=Path, help="also write the table as JSON here")
    parser.add_argument(
        "--compare",
        metavar="REV",
        help="interleave with the bench of git revision REV, built in a temporary tree",
    )
    parser.add_argument("--rounds", type=int, default=3, help="with --compare: rounds of each (default 3)")
    args = parser.parse_args(argv)
    if args.compare is not None:
        if args.rounds < 1:
            parser.error("--rounds must be ≥ 1")
        runs = compare(args.compare, args.seconds, args.rounds, args.scenario)
        if args.json is not None:
            args.json.write_text(json.dumps(runs, indent=2) + "\n")
        return 0

    scenario = load_scenario(args.scenario)
    scenario = dataclasses.replace(scenario, duration=args.seconds)
    steal_before = steal_seconds()
    run = run_sim(scenario, None, fast=False, progress=True)
    session_steal = steal_since(steal_before)
    stages = run.signals["stage_us"]
    rows = [_row(name, stages[:, i]) for i, name in enumerate(STAGES)]
    rows.append(_row("cycle (all stages)", run.signals["cycle_us"][:, 0]))
    metrics = run.metrics
    rate = metrics["cycles"] / metrics["wall_time_s"]
    print(f"control cycle over {args.seconds:.0f} s paced at 1 kHz ({metrics['cycles']} cycles)")
    print(f"{'stage':<22s}{'median µs':>12s}{'p99 µs':>10s}{'max µs':>10s}")
    for row in rows:
        print(f"{row['stage']:<22s}{row['median_us']:>12.1f}{row['p99_us']:>10.1f}{row['max_us']:>10.1f}")
    print(
        "whole slave loop (controller, its link end, physics, recording): "
        f"median {metrics['loop_median_us']:.0f} µs, "
        f"p99 {metrics['loop_p99_us']:.0f} µs, max {metrics['loop_max_us']:.0f} µs; "
        f"{metrics['loop_stalls']} stalls over 2 periods"
    )
    print(
        f"achieved loop rate {rate:.1f} Hz, deadline misses {metrics['deadline_misses']}, "
        f"steal {_seconds(session_steal)}"
    )
    print(
        f"the simulated Touch's own process: {metrics['master_late_cycles']} of its cycles began over a "
        "period late (caught up at once)"
    )
    floors = [run_floor(args.seconds, 1e-6 * metrics["loop_median_us"], kind=kind) for kind in FLOOR_KINDS]
    print(f"machine floors (loops whose only work is {metrics['loop_median_us']:.0f} µs a period, as long):")
    for floor in floors:
        print(
            f"  {floor.kind:<8s} deadline misses {floor.deadline_misses}, {floor.stalls} stalls, "
            f"work median {floor.work_median_us:.0f} µs, p99 {floor.work_p99_us:.0f} µs, "
            f"steal {_seconds(floor.steal_s)}"
        )
    if args.json is not None:
        loop = {key: metrics[key] for key in ("loop_median_us", "loop_p99_us", "loop_max_us", "loop_stalls")}
        payload = {
            "rows": rows,
            "loop_rate_hz": rate,
            "deadline_misses": metrics["deadline_misses"],
            "master_late_cycles": metrics["master_late_cycles"],
            **loop,
            "steal_s": session_steal,
            "floors": [dataclasses.asdict(floor) for floor in floors],
        }
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
