"""``teleop bench cycle --compare REV``: a revision git does not know is refused in one line, and the report
of interleaved runs reads each round's cycle median of both trees (wbc/bench/compare.py)."""

from __future__ import annotations

import pytest

from wbc.bench import compare
from wbc.bench.cycle import main as bench_cycle


def test_an_unknown_revision_is_refused_in_one_line() -> None:
    with pytest.raises(SystemExit) as refused:
        bench_cycle(["--compare", "no-such-revision-0000", "--rounds", "1"])
    message = str(refused.value.code)
    assert message.startswith("teleop: error: --compare no-such-revision-0000:")
    assert "\n" not in message


def _table(cycle_us: float, stages: dict[str, float], misses: int, spin: int) -> dict:
    rows = [
        {"stage": name, "median_us": value, "p99_us": 2 * value, "max_us": 3 * value}
        for name, value in stages.items()
    ]
    rows.append(
        {"stage": "cycle (all stages)", "median_us": cycle_us, "p99_us": 2 * cycle_us, "max_us": 3 * cycle_us}
    )
    return {
        "rows": rows,
        "loop_median_us": 4 * cycle_us,
        "deadline_misses": misses,
        "floors": [
            {"kind": "spin", "deadline_misses": spin},
            {"kind": "compute", "deadline_misses": spin + 1},
        ],
    }


def test_the_report_gives_each_rounds_ratio_and_every_stage_of_either_tree() -> None:
    runs = {
        "ours": [
            _table(60.0, {"ik": 40.0, "reference": 1.0}, 3, 2),
            _table(80.0, {"ik": 50.0, "reference": 2.0}, 5, 4),
        ],
        "old": [
            _table(150.0, {"ik": 70.0, "smooth": 30.0}, 9, 2),
            _table(160.0, {"ik": 90.0, "smooth": 40.0}, 7, 4),
        ],
    }
    lines: list[str] = []
    compare.report(runs, "ours", "old", lines.append)
    assert "cycle median, ours / old, per round: 0.40, 0.50" in lines
    stages = {line.split()[0]: line for line in lines if line.startswith("  ")}
    # Medians over the rounds, and a dash where a tree has no such stage.
    assert stages["ik"].split() == ["ik", "45.0", "|", "80.0"]
    assert stages["reference"].split() == ["reference", "1.5", "|", "—"]
    assert stages["smooth"].split() == ["smooth", "—", "|", "35.0"]
    # Each round's misses beside its spin floor's.
    first_round = [line.split() for line in lines if line.startswith("1 ")]
    assert [row[-2:] for row in first_round] == [["3", "2"], ["9", "2"]]
