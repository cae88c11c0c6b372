"""The full log of a run as MCAP: one JSON message per control cycle, every signal, opens in Foxglove.

Channel ``/cycle`` carries ``{"t": …, "<signal>": [...], …}`` per cycle (JSON Schema encoding), and
channel ``/metrics`` the run's metrics once at the end. :func:`read_log` rebuilds the signal arrays,
which is what ``teleop replay`` re-plots.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

CYCLE_TOPIC = "/cycle"
METRICS_TOPIC = "/metrics"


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
        rows = {name: _json_rows(signals[name]) for name in names}
        for i, t in enumerate(times):
            stamp = int(round(t * 1e9))
            message = {name: rows[name][i] for name in names}
            writer.add_message(cycle, log_time=stamp, data=json.dumps(message).encode(), publish_time=stamp)
        end = int(round(times[-1] * 1e9)) if len(times) else 0
        writer.add_message(metrics_channel, log_time=end, data=json.dumps(metrics).encode(), publish_time=end)
        writer.finish()


def read_log(path: Path) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The signals and metrics written by :func:`write_log`."""
    columns: dict[str, list[list[float]]] = {}
    metrics: dict[str, float] = {}
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            payload = json.loads(message.data)
            if channel.topic == METRICS_TOPIC:
                metrics = payload
                continue
            for name, value in payload.items():
                columns.setdefault(name, []).append(value)
    signals = {name: np.array(values, dtype=float) for name, values in columns.items()}
    return signals, metrics
