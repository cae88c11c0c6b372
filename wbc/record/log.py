"""The full log of a run as MCAP: one JSON message per control cycle, every signal, opens in Foxglove.

Channel ``/cycle`` carries ``{"t": …, "<signal>": [...], …}`` per cycle (JSON Schema encoding), and
channel ``/metrics`` the run's metrics once at the end. :func:`read_log` rebuilds the signal arrays,
which is what ``teleop replay`` re-plots.

Both directions stream: :func:`write_log` converts ``LOG_BLOCK_ROWS`` cycles at a time (the signals
may be memory-mapped recordings of any length), and :func:`read_log` parses into a memory-mapped
temporary table sized from the MCAP summary's message count, so neither holds a run's Python objects.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

CYCLE_TOPIC = "/cycle"
METRICS_TOPIC = "/metrics"
#: Cycles converted to JSON at a time.
LOG_BLOCK_ROWS = 2000


def _schema(signals: dict[str, np.ndarray]) -> bytes:
    properties = {name: {"type": "array", "items": {"type": "number"}} for name in signals}
    return json.dumps({"type": "object", "title": "teleop.Cycle", "properties": properties}).encode()


def _json_rows(values: np.ndarray) -> list:
    """Rows as nested lists, NaN as null (JSON has no NaN)."""
    return np.where(np.isfinite(values), values, None).tolist()


def write_log(path: Path, signals: dict[str, np.ndarray], metrics: dict[str, float]) -> None:
    """Write ``signals`` (each ``(n_cycles, k)``, with a ``t`` column in seconds) and ``metrics``."""
    times = signals["t"][:, 0]
    names = list(signals)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="wbc-teleop")
        cycle_schema = writer.register_schema("teleop.Cycle", SchemaEncoding.JSONSchema, _schema(signals))
        cycle = writer.register_channel(CYCLE_TOPIC, MessageEncoding.JSON, cycle_schema)
        metrics_schema = writer.register_schema(
            "teleop.Metrics", SchemaEncoding.JSONSchema, json.dumps({"type": "object"}).encode()
        )
        metrics_channel = writer.register_channel(METRICS_TOPIC, MessageEncoding.JSON, metrics_schema)
        for first in range(0, len(times), LOG_BLOCK_ROWS):
            block = slice(first, first + LOG_BLOCK_ROWS)
            rows = {name: _json_rows(np.asarray(signals[name][block])) for name in names}
            for i, t in enumerate(times[block].tolist()):
                stamp = int(round(t * 1e9))
                message = {name: rows[name][i] for name in names}
                writer.add_message(
                    cycle, log_time=stamp, data=json.dumps(message).encode(), publish_time=stamp
                )
        end = int(round(float(times[-1]) * 1e9)) if len(times) else 0
        writer.add_message(metrics_channel, log_time=end, data=json.dumps(metrics).encode(), publish_time=end)
        writer.finish()


def _cycle_count(path: Path) -> int | None:
    """The number of ``/cycle`` messages from the MCAP summary (None without statistics)."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None or summary.statistics is None:
        return None
    ids = [channel.id for channel in summary.channels.values() if channel.topic == CYCLE_TOPIC]
    return sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)


def read_log(path: Path) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The signals and metrics written by :func:`write_log` (signals memory-mapped, read only)."""
    path = Path(path)
    count = _cycle_count(path)
    if count is None:  # no summary: count in a first pass
        with open(path, "rb") as stream:
            count = sum(1 for _ in make_reader(stream).iter_messages(topics=[CYCLE_TOPIC]))
    metrics: dict[str, float] = {}
    columns: dict[str, tuple[int, int]] = {}
    table: np.ndarray | None = None
    row = 0
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            payload = json.loads(message.data)
            if channel.topic == METRICS_TOPIC:
                metrics = payload
                continue
            if table is None:
                width = 0
                for name, value in payload.items():
                    size = len(value) if isinstance(value, list) else 1
                    columns[name] = (width, size)
                    width += size
                table = np.memmap(
                    tempfile.TemporaryFile(prefix="wbc-log-"), np.float64, "w+", shape=(max(count, 1), width)
                )
            line = table[row]
            for name, value in payload.items():
                start, size = columns[name]
                line[start : start + size] = value
            row += 1
    if table is None:
        return {}, metrics
    return {name: table[:row, start : start + size] for name, (start, size) in columns.items()}, metrics
