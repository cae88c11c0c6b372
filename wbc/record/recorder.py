"""Per-cycle signal recording into one preallocated table.

A :class:`Recorder` is bound once to the live buffers it records (numpy arrays that their owners
refill in place every cycle); :meth:`Recorder.record` then copies all of them into row ``i`` of its
``(capacity, width)`` table with a single ``np.concatenate`` — no allocation in the loop, and one
numpy call instead of one per signal. Each signal is a column block of that table.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class Recorder:
    """Records named signals, one row per control cycle. Bind every signal before the first record."""

    def __init__(self, capacity: int) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        self.count = 0
        self._columns: dict[str, tuple[int, int]] = {}  # name → (first column, width); array columns first
        self._sources: list[np.ndarray] = []
        self._source_width = 0
        self._scalars: list[tuple[str, Callable[[], float]]] = []
        self._table: np.ndarray | None = None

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
        self._columns[name] = (-1, 1)  # placed after the array columns when the table is built
        self._scalars.append((name, getter))

    def allocate(self) -> None:
        """End the binding and allocate the table now (tens of MB for a long run take milliseconds to
        fill), so that the first :meth:`record` of a paced loop costs what the others do."""
        self._build()

    @property
    def arrays(self) -> dict[str, np.ndarray]:
        """Every signal's ``(capacity, n)`` block of the table (NaN where not yet recorded)."""
        table = self._build()
        return {name: table[:, start : start + width] for name, (start, width) in self._columns.items()}

    def record(self) -> None:
        """Copy every bound signal into the next row (silently stops when full)."""
        i = self.count
        if i >= self.capacity:
            return
        row = self._build()[i]
        if self._sources:
            np.concatenate(self._sources, out=row[: self._source_width])
        for k, (_, getter) in enumerate(self._scalars):
            row[self._source_width + k] = getter()
        self.count = i + 1

    def series(self) -> dict[str, np.ndarray]:
        """The recorded rows of every signal (views, ``(count, n)``)."""
        return {name: array[: self.count] for name, array in self.arrays.items()}

    def _check_name(self, name: str) -> None:
        if name in self._columns:
            raise ValueError(f"signal {name!r} is already bound")
        if self._table is not None:
            raise ValueError(f"signal {name!r}: bind every signal before allocate() or the first record()")

    def _build(self) -> np.ndarray:
        """The table, allocated (NaN) once the signals are known; scalar columns follow the arrays."""
        if self._table is None:
            for k, (name, _) in enumerate(self._scalars):
                self._columns[name] = (self._source_width + k, 1)
            self._table = np.full((self.capacity, self._source_width + len(self._scalars)), np.nan)
        return self._table
