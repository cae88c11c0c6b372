"""The per-cycle recorder: bound live buffers are copied row by row into a bounded ring that streams
to a column file; what comes back (memory-mapped) is what the buffers held at each record."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.record.recorder import Recorder, layout_path, read_recording


def test_rows_hold_what_the_live_buffers_held_at_each_record(tmp_path) -> None:
    """More rows than the ring holds, flushed block by block: every row comes back, in order, from the
    file (and from a second reader of the same file)."""
    position, flags, late = np.zeros(3), np.zeros((2, 2)), np.zeros(1)
    counter = {"k": 0}
    recorder = Recorder(tmp_path / "rec.f64", block_rows=4, blocks=2)
    recorder.bind("position", position)
    recorder.bind("flags", flags)
    recorder.bind_scalar("k", lambda: counter["k"])
    recorder.bind_late("late", late)
    n = 23  # ring of 8 rows: wraps around twice, a partial block at the end
    for k in range(n):
        position[:] = (k, 2 * k, 3 * k)
        flags[:] = k
        counter["k"] = k
        recorder.record()
        late[0] = -k  # known after the row was recorded
        recorder.complete()
        recorder.flush_block()
    assert recorder.forced_flushes == 0
    assert recorder.flushed < n  # the newest rows are still in the ring
    for series in (recorder.series(), read_recording(tmp_path / "rec.f64")):
        np.testing.assert_array_equal(series["position"], [[k, 2 * k, 3 * k] for k in range(n)])
        np.testing.assert_array_equal(
            series["flags"], np.repeat(np.arange(n, dtype=float)[:, None], 4, axis=1)
        )
        np.testing.assert_array_equal(series["k"][:, 0], np.arange(n))
        np.testing.assert_array_equal(series["late"][:, 0], -np.arange(n))
    assert (tmp_path / "rec.f64").stat().st_size == n * recorder.width * 8


def test_a_full_ring_forces_a_write_and_loses_nothing() -> None:
    """A loop that never flushes: the ring (8 rows) fills and record() writes the oldest block itself."""
    value = np.zeros(1)
    recorder = Recorder(None, block_rows=4, blocks=2)
    recorder.bind("v", value)
    for k in range(50):
        value[0] = k
        recorder.record()
    assert recorder.forced_flushes == (50 - 8 + 3) // 4
    np.testing.assert_array_equal(recorder.series()["v"][:, 0], np.arange(50.0))


def test_memory_is_the_ring_whatever_the_length() -> None:
    """The ring is allocated once; a hundred thousand rows later it is the same array."""
    recorder = Recorder(None, block_rows=100, blocks=4)
    recorder.bind("x", np.ones(10))
    recorder.allocate()
    ring = recorder._ring
    for _ in range(100_000):
        recorder.record()
        recorder.flush_block()
    assert recorder._ring is ring and ring.shape == (400, 10)
    assert recorder.series()["x"].shape == (100_000, 10)


def test_what_a_killed_process_wrote_can_be_read(tmp_path) -> None:
    """The layout is written before the first row: the file alone (no close) gives the flushed rows."""
    value = np.zeros(2)
    path = tmp_path / "rec.f64"
    recorder = Recorder(path, block_rows=5, blocks=2)
    recorder.bind("v", value)
    recorder.allocate()
    assert layout_path(path).is_file()
    for k in range(12):
        value[:] = k
        recorder.record()
        recorder.flush_block()
    recorder._file.flush()
    np.testing.assert_array_equal(read_recording(path)["v"][:, 0], np.arange(10.0))  # two blocks of five


def test_allocate_ends_the_binding() -> None:
    recorder = Recorder()
    recorder.bind("x", np.ones(2))
    recorder.allocate()
    with pytest.raises(ValueError, match="before allocate"):
        recorder.bind("late", np.zeros(1))
    other = Recorder()
    other.bind("x", np.ones(1))
    with pytest.raises(ValueError, match="already bound"):
        other.bind("x", np.ones(1))
