"""The per-cycle recorder: bound live buffers are copied row by row into one preallocated table."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.record.recorder import Recorder


def test_rows_hold_what_the_live_buffers_held_at_each_record() -> None:
    position, flags = np.zeros(3), np.zeros((2, 2))
    counter = {"k": 0}
    recorder = Recorder(4)
    recorder.bind("position", position)
    recorder.bind("flags", flags)
    recorder.bind_scalar("k", lambda: counter["k"])
    for k in range(5):  # one more than the capacity: the fifth is dropped
        position[:] = (k, 2 * k, 3 * k)
        flags[:] = k
        counter["k"] = k
        recorder.record()
    series = recorder.series()
    assert recorder.count == 4
    np.testing.assert_array_equal(series["position"], [[k, 2 * k, 3 * k] for k in range(4)])
    np.testing.assert_array_equal(series["flags"], np.repeat(np.arange(4.0)[:, None], 4, axis=1))
    np.testing.assert_array_equal(series["k"][:, 0], np.arange(4.0))


def test_allocate_builds_the_table_once_and_ends_the_binding() -> None:
    recorder = Recorder(3)
    recorder.bind("x", np.ones(2))
    recorder.allocate()
    table = recorder.arrays["x"].base
    recorder.record()
    assert recorder.arrays["x"].base is table  # record() found the table allocate() built
    assert np.isnan(recorder.arrays["x"][1:]).all()
    with pytest.raises(ValueError, match="before allocate"):
        recorder.bind("late", np.zeros(1))
