"""Scenarios that several test files run (as the dictionaries a scenario file holds), and a way to run
one without the outputs its test never reads."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest

#: Reach, trace, press on the contact block for 1.6 s, come back up, release (7.6 s). The approach
#: to the declared block ends at its touch speed, so the tool touches ≈ 0.5 s after the stylus stops.
PRESS = {
    "duration": 7.6,
    "master": {
        "waypoints": [
            {"t": 0.0, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 0},
            {"t": 0.3, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 1.3, "pos_mm": [0, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 2.0, "pos_mm": [15, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 2.7, "pos_mm": [0, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 4.2, "pos_mm": [0, -58, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 5.8, "pos_mm": [0, -58, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 6.8, "pos_mm": [0, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 7.0, "pos_mm": [0, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 0},
        ]
    },
    "retarget": {"position_scale": 2.5, "force_scale": 0.1},
    "obstacles": [
        {
            "name": "press_block",
            "type": "box",
            "pos": [0.555, -0.11, 0.0175],
            "size": [0.1, 0.1, 0.035],
            "contact": True,
        },
        {"name": "pillar", "type": "cylinder", "pos": [0.3, 0.3, 0.2], "size": [0.04, 0.4], "contact": False},
    ],
}
#: The same operator without the press (free motion only, 3 s).
FREE = {**PRESS, "duration": 3.0}


@contextmanager
def without_plots() -> Iterator[None]:
    """Sessions run inside write all their outputs but the four plots (matplotlib's 2 s or so a run):
    for fixtures that read a run's log, dataset or video, never its pictures. The plots themselves are
    checked where they are the point (tests/test_sim_session.py: the end-to-end run, the re-plot)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("wbc.record.outputs.plot_run", lambda *args, **kwargs: [])
        yield
