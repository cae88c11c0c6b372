"""``teleop bench recorder``: what recording costs a paced 1 kHz loop, and where its writes belong.

A loop paced like the session's (:class:`~wbc.timing.pacing.RateKeeper`) spins ``--work`` µs per
cycle (the session loop's median work) and records a row of ``--width`` float64 columns (the
session's) into a :class:`~wbc.record.recorder.Recorder` streaming to a file. Two ways of writing
its blocks are interleaved in 1 s rounds: ``idle`` — in the slack of the period, after the work is
timed (what the session does) — and ``inline`` — right after the record, inside the work. Reported
per way: ``record()`` and block-write times (median, p99, max), the loop's work p99 and its deadline
misses; beside them the machine's floor: the same loop without a recorder.

Run as ``teleop bench recorder [--seconds 20] [--work 300] [--width 100]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from wbc.record.recorder import BLOCK_ROWS, Recorder
from wbc.timing.pacing import RateKeeper

PERIOD_S = 1e-3
WAYS = ("idle", "inline", "floor")


def _round(way: str, cycles: int, work_s: float, recorder: Recorder, source: np.ndarray, out: dict) -> None:
    clock = time.perf_counter
    samples = out[way]

    def after_work(seconds: float) -> None:
        samples["work"].append(seconds)

    def flush() -> None:
        t0 = clock()
        if recorder.flush_block():
            samples["flush"].append(clock() - t0)

    pacer = RateKeeper(PERIOD_S, clock, after_work=after_work, idle=flush if way == "idle" else None)
    for k in range(cycles):
        end = clock() + work_s
        while clock() < end:
            pass
        if way != "floor":
            source[0] = k
            t0 = clock()
            recorder.record()
            samples["record"].append(clock() - t0)
            if way == "inline":
                flush()
        pacer.wait()
    samples["misses"] += pacer.misses


def _summary(values: list[float]) -> str:
    if not values:
        return f"{'—':>8s}{'—':>8s}{'—':>8s}"
    us = 1e6 * np.asarray(values)
    return f"{np.median(us):8.1f}{np.percentile(us, 99):8.1f}{us.max():8.0f}"


def run(seconds: float, work_us: float, width: int, block_rows: int = BLOCK_ROWS) -> dict:
    """Interleave the ways in 1 s rounds for ``seconds`` each; the raw samples per way."""
    out = {way: {"work": [], "record": [], "flush": [], "misses": 0} for way in WAYS}
    source = np.zeros(width)
    with tempfile.TemporaryDirectory(prefix="wbc-bench-recorder-") as folder:
        recorder = Recorder(
            Path(folder) / "bench.f64", block_rows=block_rows, blocks=max(2, 3200 // block_rows)
        )
        recorder.bind("row", source)
        recorder.allocate()
        for _ in range(int(round(seconds))):
            for way in WAYS:
                _round(way, int(round(1.0 / PERIOD_S)), 1e-6 * work_us, recorder, source, out)
        recorder.close()
        out["forced_flushes"] = recorder.forced_flushes
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="teleop bench recorder", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="seconds per way (default 20)")
    parser.add_argument(
        "--work", type=float, default=300.0, help="µs of spinning work per cycle (default 300)"
    )
    parser.add_argument("--width", type=int, default=100, help="float64 columns per row (default 100)")
    parser.add_argument(
        "--block-rows", type=int, default=BLOCK_ROWS, help=f"rows per write (default {BLOCK_ROWS})"
    )
    args = parser.parse_args(argv)
    out = run(args.seconds, args.work, args.width, args.block_rows)
    block_kb = args.block_rows * args.width * 8 / 1e3
    print(f"recording a {args.width}-column row per cycle, paced at 1 kHz with {args.work:.0f} µs of work,")
    print(f"blocks of {args.block_rows} rows ({block_kb:.0f} kB); {args.seconds:.0f} s per way, interleaved")
    print(f"{'way':<8s}{'record() µs: median p99 max':>30s}{'block write µs: median p99 max':>34s}"
          f"{'work p99 µs':>13s}{'misses':>8s}")  # fmt: skip
    for way in WAYS:
        s = out[way]
        work_p99 = 1e6 * np.percentile(s["work"], 99)
        print(
            f"{way:<8s}{_summary(s['record']):>30s}{_summary(s['flush']):>34s}{work_p99:13.1f}{s['misses']:8d}"
        )
    print(f"forced writes (ring full): {out['forced_flushes']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
