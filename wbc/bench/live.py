"""``teleop bench live``: what the live view costs a paced session, measured within one run.

Rounds of four runs of ``--seconds`` each, interleaved so that the machine's drift (this VM's speed
swings 2× within minutes) falls on all of them alike: a paced ``teleop sim`` without the live view, one
with it (the order alternating between rounds), then the machine's two floors (loops paced the same way
whose only work is the live-less session's median loop work, spent spinning or on fixed float work:
wbc/bench/machine_floor.py). Reported per run and as the median over the rounds: deadline misses, loop
median/p99/max (µs), stalls over two periods, steal time; with the live view also the frames logged and
dropped. Then, in this process, the cost of :meth:`~wbc.record.live.LiveStream.tick` per loop cycle
(median of repeated timings of 100,000 calls, against an empty method call), and the live process's
time to log one frame.

Run as ``teleop bench live [--seconds 10] [--rounds 3] [--json FILE]`` or ``python -m wbc.bench.live``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from sim.scenario import load_scenario
from wbc.bench.machine_floor import FLOOR_KINDS, run_floor
from wbc.record.live import LIVE_SIGNALS, LiveScene, LiveStream
from wbc.runtime.live_view import LiveOptions
from wbc.runtime.session import run_sim
from wbc.timing.steal import steal_seconds, steal_since

KEYS = ("deadline_misses", "loop_median_us", "loop_p99_us", "loop_max_us", "loop_stalls")


def _session(seconds: float, live: bool) -> dict:
    scenario = dataclasses.replace(load_scenario(None), duration=seconds)
    options = LiveOptions(announce=lambda url: None) if live else None
    before = steal_seconds()
    metrics = run_sim(scenario, None, fast=False, progress=False, live=options).metrics
    row = {key: metrics[key] for key in KEYS} | {"steal_s": steal_since(before)}
    if live:
        row |= {"live_frames": metrics["live_frames"], "live_dropped": metrics["live_dropped"]}
    return row


def _tick_cost_ns(repeats: int = 7, calls: int = 100_000) -> tuple[float, float]:
    """Median ns per call of LiveStream.tick (stride 20, as at 50 Hz of 1 kHz) and of an empty method."""
    from robots import a2085

    scene = LiveScene(urdf=a2085.URDF_PATH, joint_names=a2085.JOINT_NAMES)
    signals = {name: np.zeros(width) for name, width in LIVE_SIGNALS.items()}
    stream = LiveStream(scene, signals, 1e-3)  # a 60 s ring: the child paints at most its 3000 frames

    class Empty:
        def tick(self, t: float) -> None:
            pass

    empty = Empty()
    ticks, empties = [], []
    try:
        for _ in range(repeats):
            for target, out in ((stream, ticks), (empty, empties)):
                start = time.perf_counter_ns()
                for _ in range(calls):
                    target.tick(0.0)
                out.append((time.perf_counter_ns() - start) / calls)
    finally:
        stream.close()
    return statistics.median(ticks), statistics.median(empties)


def _paint_cost_ms(frames: int = 500) -> float:
    """Wall time per frame (ms) the live process's painter takes to log a frame of the default scene
    (to an .rrd file sink, in this process), median of five batches."""
    import tempfile

    from robots.model import load_robot
    from sim.world import scene_spec
    from wbc.record.live import LiveJob, _Painter
    from wbc.runtime.live_view import scene_from_model

    scenario = load_scenario(None)
    scene = scene_from_model(scene_spec(scenario.obstacles).compile(), load_robot(), np.eye(3), 1.0)
    layout, column = {}, 1
    for name, width in LIVE_SIGNALS.items():
        layout[name] = (column, width)
        column += width
    row = np.zeros(column)
    start = layout["q"][0]
    row[start : start + 6] = scenario.robot.q0
    start = layout["target_rot"][0]
    row[start : start + 9] = np.eye(3).ravel()
    with tempfile.TemporaryDirectory() as folder:
        job = LiveJob(scene, "", 1, column, layout, 50.0, str(Path(folder) / "bench.rrd"))
        painter = _Painter(job)
        batches = []
        for b in range(5):
            begin = time.perf_counter()
            for k in range(frames // 5):
                row[0] = (b * frames // 5 + k) * 0.02
                painter.paint(row)
            batches.append(1e3 * (time.perf_counter() - begin) / (frames // 5))
        painter.close()
    return statistics.median(batches)


def _median(rows: list[dict], key: str) -> float:
    values = [row[key] for row in rows if row.get(key) is not None]
    return float(np.median(values)) if values else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="teleop bench live", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each run (default 10 s)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the four runs (default 3)")
    parser.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = parser.parse_args(argv)

    runs: dict[str, list[dict]] = {"off": [], "live": [], "spin": [], "compute": []}
    for r in range(args.rounds):
        order = ("off", "live") if r % 2 == 0 else ("live", "off")
        for kind in order:
            runs[kind].append(_session(args.seconds, live=kind == "live"))
        work_s = 1e-6 * runs["off"][-1]["loop_median_us"]
        for kind in FLOOR_KINDS:
            floor = run_floor(args.seconds, work_s, kind=kind)
            runs[kind].append(
                {
                    "deadline_misses": floor.deadline_misses,
                    "loop_median_us": floor.work_median_us,
                    "loop_p99_us": floor.work_p99_us,
                    "loop_max_us": float("nan"),
                    "loop_stalls": floor.stalls,
                    "steal_s": floor.steal_s,
                }
            )
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    tick_ns, empty_ns = _tick_cost_ns()
    paint_ms = _paint_cost_ms()

    print(f"paced default scenario, {args.seconds:.0f} s a run, {args.rounds} interleaved rounds (1 kHz)")
    print(
        f"{'run':<17s}{'misses':>7s}{'median µs':>11s}{'p99 µs':>9s}{'max µs':>9s}"
        f"{'stalls':>8s}{'steal s':>9s}"
    )
    for kind, rows in runs.items():
        label = {"off": "sim", "live": "sim --live", "spin": "floor spin", "compute": "floor compute"}[kind]
        for i, row in enumerate(rows):
            steal = row["steal_s"]
            print(
                f"{label + f' #{i + 1}':<17s}{row['deadline_misses']:>7d}{row['loop_median_us']:>11.0f}"
                f"{row['loop_p99_us']:>9.0f}{row['loop_max_us']:>9.0f}{row['loop_stalls']:>8d}"
                f"{'?' if steal is None else f'{steal:.2f}':>9s}"
                + (
                    f"   frames {row['live_frames']}, dropped {row['live_dropped']}"
                    if "live_frames" in row
                    else ""
                )
            )
    print("medians over the rounds:")
    summary = {kind: {key: _median(rows, key) for key in (*KEYS, "steal_s")} for kind, rows in runs.items()}
    for kind, values in summary.items():
        print(
            f"  {kind:<8s} misses {values['deadline_misses']:.0f}, loop median "
            f"{values['loop_median_us']:.0f} µs, p99 {values['loop_p99_us']:.0f} µs, "
            f"stalls {values['loop_stalls']:.0f}"
        )
    print(f"LiveStream.tick: {tick_ns:.0f} ns per loop cycle (an empty method call: {empty_ns:.0f} ns)")
    print(f"the live process: {paint_ms:.2f} ms (wall) to log one frame")
    if args.json is not None:
        payload = {"seconds": args.seconds, "runs": runs, "medians": summary, "tick_ns": tick_ns}
        payload["empty_call_ns"] = empty_ns
        payload["paint_ms"] = paint_ms
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
