"""Per-cycle signal recording into a bounded ring, streamed to a column file on disk.

A :class:`Recorder` is bound once to the live buffers it records (numpy arrays that their owners
refill in place every cycle); :meth:`Recorder.record` then copies all of them into the next row of a
fixed ``(ring_rows, width)`` ring with a single ``np.concatenate`` — no allocation in the loop, and one
numpy call instead of one per signal. Each signal is a column block of that row.

Memory stays flat however long the run: the ring holds ``blocks × block_rows`` rows and
:meth:`flush_block` writes the oldest complete block of rows to the recording file, one ``write`` of
``block_rows × width × 8`` bytes. A paced loop calls it in the slack of its period
(:class:`~wbc.timing.pacing.RateKeeper`'s ``idle``), after its work has been timed, so the write
stays off the deadline; only if the loop never has the time and the ring fills up does
:meth:`record` write a block itself (counted in :attr:`Recorder.forced_flushes`).

The recording is ``<path>`` (float64 rows, C order) with ``<path>.json`` beside it (the column
layout, written before the first row), so what a killed process recorded can still be read.
:func:`read_recording` maps it back as ``(rows, k)`` arrays without loading it into memory.

Rows are written once complete: the newest row stays in the ring until the next :meth:`record` or
:meth:`close`, so that :meth:`complete` can still fill its *late* columns — values known only after
the row was recorded, such as the loop iteration's work time.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: Rows per write: 100 ms of a 1 kHz loop, ~80 kB for the session's ~100 columns.
BLOCK_ROWS = 100
#: Blocks the ring holds: 3.2 s of a 1 kHz loop may pass without a flush before one is forced.
RING_BLOCKS = 32


def layout_path(path: Path) -> Path:
    return path.with_name(path.name + ".json")


class Recorder:
    """Records named signals, one row per control cycle (module docstring). Bind every signal, then
    :meth:`allocate` (or the first :meth:`record`); :meth:`close` ends the recording.

    ``path`` None records into an anonymous temporary file (gone with the process).
    """

    def __init__(
        self, path: Path | None = None, block_rows: int = BLOCK_ROWS, blocks: int = RING_BLOCKS
    ) -> None:
        if block_rows <= 0 or blocks < 2:
            raise ValueError(f"need block_rows > 0 and blocks ≥ 2, got {block_rows} and {blocks}")
        self.path = Path(path) if path is not None else None
        self.block_rows = block_rows
        self.ring_rows = block_rows * blocks
        self.count = 0
        self.flushed = 0
        self.forced_flushes = 0
        self._columns: dict[str, tuple[int, int]] = {}  # name → (first column, width); array columns first
        self._sources: list[np.ndarray] = []
        self._source_width = 0
        self._scalars: list[tuple[str, Callable[[], float]]] = []
        self._late: list[tuple[str, np.ndarray]] = []
        self._late_slices: list[tuple[int, int, np.ndarray]] = []
        self._ring: np.ndarray | None = None
        self._file = None
        self._closed = False

    # ---------------------------------------------------------------- binding
    def bind(self, name: str, source: np.ndarray) -> None:
        """Record the live array ``source`` (its shape is fixed from now on) under ``name``."""
        self._check_name(name)
        flat = source.reshape(-1)
        self._columns[name] = (self._source_width, flat.size)
        self._sources.append(flat)
        self._source_width += flat.size

    def bind_scalar(self, name: str, getter: Callable[[], float]) -> None:
        """Record the value ``getter()`` returns each cycle under ``name``."""
        self._check_name(name)
        self._columns[name] = (-1, 1)  # placed after the array columns when the ring is built
        self._scalars.append((name, getter))

    def bind_late(self, name: str, source: np.ndarray) -> None:
        """Record the live array ``source`` into the newest row when :meth:`complete` is called."""
        self._check_name(name)
        self._columns[name] = (-1, source.size)
        self._late.append((name, source.reshape(-1)))

    def allocate(self) -> None:
        """End the binding: build the ring (NaN), open the recording and write its layout, so that
        the first :meth:`record` of a paced loop costs what the others do."""
        self._build()

    @property
    def columns(self) -> dict[str, tuple[int, int]]:
        """Every signal's (first column, width) in a row."""
        self._build()
        return dict(self._columns)

    @property
    def width(self) -> int:
        return self._build().shape[1]

    # ---------------------------------------------------------------- the loop
    def record(self) -> None:
        """Copy every bound signal into the next row (writing a block first if the ring is full)."""
        ring = self._build()
        i = self.count
        if i - self.flushed >= self.ring_rows:
            self.forced_flushes += 1
            self.flush_block(force=True)
        row = ring[i % self.ring_rows]
        if self._sources:
            np.concatenate(self._sources, out=row[: self._source_width])
        for k, (_, getter) in enumerate(self._scalars):
            row[self._source_width + k] = getter()
        self.count = i + 1

    def complete(self) -> None:
        """Fill the newest row's late columns from their sources."""
        if self.count:
            row = self._ring[(self.count - 1) % self.ring_rows]
            for start, stop, source in self._late_slices:
                row[start:stop] = source

    def flush_block(self, force: bool = False) -> bool:
        """Write the oldest ``block_rows`` complete rows (every row but the newest) if that many are
        waiting, or with ``force`` whatever is; True if it wrote."""
        ready = self.count - 1 - self.flushed
        if ready <= 0 or (ready < self.block_rows and not force):
            return False
        self._write(min(ready, self.block_rows))
        return True

    # ---------------------------------------------------------------- the end
    def close(self) -> None:
        """Write every row still in the ring and close the recording (idempotent)."""
        if self._closed:
            return
        self._build()
        while self.count - self.flushed > 0:
            self._write(min(self.count - self.flushed, self.block_rows))
        self._file.flush()
        self._closed = True

    def series(self) -> dict[str, np.ndarray]:
        """Every signal's recorded rows, ``(count, k)`` views of the memory-mapped recording (read
        only); closes the recording first."""
        self.close()
        if self.count == 0:
            return {name: np.empty((0, width)) for name, (_, width) in self._columns.items()}
        table = np.memmap(self._file, dtype=np.float64, mode="r", shape=(self.count, self.width))
        return _views(table, self._columns)

    # ---------------------------------------------------------------- internals
    def _write(self, rows: int) -> None:
        start = self.flushed % self.ring_rows
        stop = start + rows
        ring = self._ring
        if stop <= self.ring_rows:
            self._write_all(ring[start:stop])
        else:  # wraps around the end of the ring
            self._write_all(ring[start:])
            self._write_all(ring[: stop - self.ring_rows])
        self.flushed += rows

    def _write_all(self, rows: np.ndarray) -> None:
        """Write whole rows (an unbuffered write may return early, e.g. when a signal arrives)."""
        view = memoryview(rows).cast("B")
        while view:
            view = view[self._file.write(view) :]

    def _check_name(self, name: str) -> None:
        if name in self._columns:
            raise ValueError(f"signal {name!r} is already bound")
        if self._ring is not None:
            raise ValueError(f"signal {name!r}: bind every signal before allocate() or the first record()")

    def _build(self) -> np.ndarray:
        """The ring, allocated once the signals are known: array columns, then scalars, then late ones."""
        if self._ring is None:
            column = self._source_width
            for name, _ in self._scalars:
                self._columns[name] = (column, 1)
                column += 1
            for name, source in self._late:
                self._columns[name] = (column, source.size)
                self._late_slices.append((column, column + source.size, source))
                column += source.size
            self._ring = np.full((self.ring_rows, column), np.nan)
            if self.path is None:
                self._file = tempfile.TemporaryFile(prefix="wbc-recording-")
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                layout = {"dtype": "<f8", "width": column, "columns": self._columns}
                layout_path(self.path).write_text(json.dumps(layout) + "\n")
                self._file = open(self.path, "w+b", buffering=0)  # noqa: SIM115 — open for the whole run
        return self._ring


def _views(table: np.ndarray, columns: dict[str, tuple[int, int]]) -> dict[str, np.ndarray]:
    return {name: table[:, start : start + width] for name, (start, width) in columns.items()}


def read_recording(path: Path) -> dict[str, np.ndarray]:
    """The signals of a recording file (every complete row, also of a run that was killed), as
    read-only ``(rows, k)`` views of the memory-mapped file."""
    path = Path(path)
    layout = json.loads(layout_path(path).read_text())
    width = int(layout["width"])
    rows = path.stat().st_size // (8 * width)
    columns = {name: (int(start), int(w)) for name, (start, w) in layout["columns"].items()}
    if rows == 0:
        return {name: np.empty((0, w)) for name, (_, w) in columns.items()}
    table = np.memmap(path, dtype=np.float64, mode="r", shape=(rows, width))
    return _views(table, columns)
