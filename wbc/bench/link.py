"""``teleop bench link``: the link's one-way latency and jitter over UDP and Zenoh on loopback, side by
side, what each kind of received datagram costs the slave's loop, and (``--flood``) a driven session
with and without a flood of forged datagrams.

Latency. In one process, one thread, on one clock (``time.perf_counter``): each sample is sent, then
the receiving end is polled in a spin until it has it; one-way latency = receive time − send time.
The four rows are interleaved sample by sample so that the machine's swings hit all of them alike:
raw UDP sockets and raw Zenoh put/try_recv (the floors: what the transports cost with no protocol)
and the link ends themselves (keyed sessions: encode, HMAC, checks). Median, p99 and jitter (the
p99 − median spread; also the standard deviation) in µs.

Receive cost. A keyed slave end with a confirmed session gets batches of one kind of datagram; the
time of the ``poll`` that drains a batch, less that of an empty ``poll``, divided by the batch size,
is that kind's cost per datagram: an accepted packet, one of another session (refused by its id, no
HMAC), one with this session's id and a forged tag (refused by the HMAC), and, with the session
pending (the socket not yet pinned), one from another address. Forged datagrams from another address
while the session is pinned never reach the loop: the kernel drops them.

Flood (``--flood``): ``teleop slave`` + ``teleop master`` (simulated Touch) for a few seconds, quiet,
then again under ``--flood-rate`` forged datagrams per second from another address, alternated
``--flood-pairs`` times; the slave's deadline misses, stale packets, watchdog trips and received
packets of every run, and a machine floor (a paced loop of fixed work) beside them.

Run as ``teleop bench link [--samples 2000] [--flood] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

from robots.interfaces import MasterSample
from wbc.bench.machine_floor import run_floor
from wbc.link.packets import Kind
from wbc.link.udp import UdpLink
from wbc.link.zenoh_link import ZenohLink, import_zenoh, zenoh_config

KEY = b"bench-key-0123456789abcdef"
TELEOP = [sys.executable, "-m", "wbc.cli"]


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spin(receive, limit_s: float = 0.5) -> float:
    """Spin on ``receive()`` until it yields something; the clock then (NaN after ``limit_s``)."""
    clock = time.perf_counter
    start = clock()
    while receive() is None:
        if clock() - start > limit_s:
            return float("nan")
    return clock()


class _RawUdp:
    name = "udp raw socket"

    def __init__(self) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.setblocking(False)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.connect(self.rx.getsockname())
        self.data = bytes(232)
        self.buffer = bytearray(2048)

    def _recv(self):
        try:
            return self.rx.recv_into(self.buffer)
        except BlockingIOError:
            return None

    def once(self) -> float:
        sent = time.perf_counter()
        self.tx.send(self.data)
        return _spin(self._recv) - sent

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


class _RawZenoh:
    name = "zenoh raw put/try_recv"

    def __init__(self) -> None:
        zenoh = import_zenoh()
        endpoint = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
        self.sessions = [
            zenoh.open(zenoh_config(listen=[endpoint])),
            zenoh.open(zenoh_config(connect=[endpoint])),
        ]
        self.subscriber = self.sessions[0].declare_subscriber(
            "wbc-bench/raw", zenoh.handlers.RingChannel(256)
        )
        self.publisher = self.sessions[1].declare_publisher(
            "wbc-bench/raw",
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self.data = bytes(232)
        time.sleep(0.5)

    def once(self) -> float:
        sent = time.perf_counter()
        self.publisher.put(self.data)
        return _spin(self.subscriber.try_recv) - sent

    def close(self) -> None:
        self.subscriber.undeclare()
        self.publisher.undeclare()
        for session in self.sessions:
            session.close()


class _LinkPair:
    """A keyed master → slave link pair with its session open."""

    def __init__(self, name: str, master, slave) -> None:
        self.name, self.master, self.slave = name, master, slave
        self.sample = MasterSample()
        deadline = time.monotonic() + 10.0
        while master.session is None:
            master.poll()
            slave.poll()
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name}: no session within 10 s")
            time.sleep(1e-3)
        self.once()  # the first data packet confirms the slave's pending session

    def once(self) -> float:
        sent = time.perf_counter()
        self.master.send(self.sample)
        return _spin(self.slave.poll) - sent

    def close(self) -> None:
        self.master.close()
        self.slave.close()


def _udp_pair() -> _LinkPair:
    slave = UdpLink.slave_end(key=KEY, max_age=10.0)
    return _LinkPair("udp link (keyed session)", UdpLink.master_end(slave.address, key=KEY), slave)


def _zenoh_pair() -> _LinkPair:
    endpoint = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    slave = ZenohLink.slave_end(listen=[endpoint], key=KEY, max_age=10.0, prefix="wbc-bench/link")
    master = ZenohLink.master_end(connect=[endpoint], key=KEY, prefix="wbc-bench/link")
    return _LinkPair("zenoh link (keyed session)", master, slave)


def _stats(values: np.ndarray) -> dict[str, float]:
    us = 1e6 * values[np.isfinite(values)]
    if not len(us):
        us = np.array([np.nan])
    median, p99 = float(np.median(us)), float(np.percentile(us, 99))
    return {
        "median_us": median,
        "p99_us": p99,
        "jitter_p99_minus_median_us": p99 - median,
        "std_us": float(np.std(us)),
        "lost": int(np.count_nonzero(~np.isfinite(values))),
    }


def latency(samples: int) -> list[dict]:
    """The four rows of the module docstring, interleaved sample by sample."""
    rows = [_RawUdp(), _udp_pair(), _RawZenoh(), _zenoh_pair()]
    results = np.empty((len(rows), samples))
    try:
        for _ in range(50):  # warm-up
            for row in rows:
                row.once()
        for k in range(samples):
            for i, row in enumerate(rows):
                results[i, k] = row.once()
    finally:
        for row in rows:
            row.close()
    return [{"transport": row.name, **_stats(results[i])} for i, row in enumerate(rows)]


def receive_cost(batch: int = 64, rounds: int = 200) -> list[dict]:
    """Cost per received datagram of each kind (module docstring), batches interleaved."""
    unbounded = {"max_age": 1e6, "receive_budget_s": 1.0}  # the whole batch in one poll
    slave = UdpLink.slave_end(key=KEY, **unbounded)
    master = UdpLink.master_end(slave.address, key=KEY, max_age=1e6)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    pending_slave = UdpLink.slave_end(key=KEY, **unbounded)
    pending_master = UdpLink.master_end(pending_slave.address, key=KEY, max_age=1e6)
    try:
        for a, b in ((master, slave), (pending_master, pending_slave)):
            while a.session is None:
                a.poll()
                b.poll()
                time.sleep(1e-3)
        master.send(MasterSample())
        time.sleep(0.01)
        slave.poll()  # confirmed and pinned
        sample = MasterSample()
        codec = master.session.codecs[Kind.MASTER]
        foreign = bytes(master.session.codecs[Kind.MASTER].encode(sample, 0, 0.0))
        foreign = foreign[:8] + struct.pack("<Q", master.session.id ^ 1) + foreign[16:]
        foreign = foreign[:-20] + struct.pack("<I", zlib.crc32(foreign[:-20])) + foreign[-16:]
        forged_tag = bytes(codec.encode(sample, 0, 0.0))[:-16] + os.urandom(16)
        addressed = bytes(pending_master.encode(sample))
        kinds = {
            "accepted (valid, keyed)": lambda: master.send(sample),
            "refused: another session's id (no HMAC)": lambda: master.send_bytes(foreign),
            "refused: forged tag (HMAC computed)": lambda: master.send_bytes(forged_tag),
            "refused: another address (session pending)": lambda: other.sendto(
                addressed, pending_slave.address
            ),
        }
        receivers = {name: (pending_slave if "address" in name else slave) for name in kinds}
        costs = {name: [] for name in kinds}
        empty = []
        clock = time.perf_counter_ns
        for _ in range(rounds):
            start = clock()
            slave.poll()
            empty.append(clock() - start)
            for name, send in kinds.items():
                for _ in range(batch):
                    send()
                time.sleep(0.002)  # all landed
                receiver = receivers[name]
                start = clock()
                receiver.poll()
                costs[name].append(clock() - start)
        floor = float(np.median(empty))
        rows = [
            {
                "datagram": "(an empty poll)",
                "median_us": 1e-3 * floor,
                "p99_us": 1e-3 * float(np.percentile(empty, 99)),
            }
        ]
        for name, values in costs.items():
            per = (np.array(values) - floor) / batch
            rows.append(
                {
                    "datagram": name,
                    "median_us": 1e-3 * float(np.median(per)),
                    "p99_us": 1e-3 * float(np.percentile(per, 99)),
                }
            )
        return rows
    finally:
        for end in (slave, master, pending_slave, pending_master):
            end.close()
        other.close()


def _flooder_script(port: int, rate: float, seconds: float) -> str:
    return f"""
import os, socket, struct, time, zlib
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
head = struct.pack("<HBBIQddd", 0x5754, 2, 1, 0, 0, 0.0, 0.0, -1.0) + bytes(172)
body = head + struct.pack("<I", zlib.crc32(head))
sent, start, burst = 0, time.monotonic(), max(1, int({rate} / 1000))
while time.monotonic() - start < {seconds}:
    for _ in range(burst):
        try:
            sock.sendto(body + os.urandom(16), ("127.0.0.1", {port}))
            sent += 1
        except OSError:
            pass
    time.sleep(max(0.0, start + sent / {rate} - time.monotonic()))
print(sent)
"""


def driven_session(rate: float, seconds: float, workdir: Path) -> dict:
    """One ``teleop slave`` + ``teleop master`` session of ``seconds``, flooded at ``rate`` (0: quiet)
    once the session is open; the slave's metrics and the datagrams the flood sent."""
    port = _free_port(socket.SOCK_DGRAM)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("WBC_TELEOP_KEY", None)
    out = workdir / f"flood-{int(rate)}"
    err_path = workdir / f"flood-{int(rate)}.err"
    with err_path.open("w") as err:
        slave = subprocess.Popen(
            [*TELEOP, "slave", "--listen", f"127.0.0.1:{port}", "--out", str(out), "--duration", "120"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
    master = flood = None
    try:
        master = subprocess.Popen(
            [*TELEOP, "master", "--to", f"127.0.0.1:{port}", "--duration", str(seconds + 2.0)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 120
        while "session 1 open" not in err_path.read_text():
            if time.monotonic() > deadline:
                raise RuntimeError("the session did not open")
            time.sleep(0.05)
        time.sleep(1.0)
        if rate:
            flood = subprocess.Popen(
                [sys.executable, "-c", _flooder_script(port, rate, seconds)],
                stdout=subprocess.PIPE,
                text=True,
            )
        master.wait(timeout=120)
        sent = int(flood.communicate(timeout=60)[0]) if flood is not None else 0
        slave.send_signal(signal.SIGTERM)
        slave.wait(timeout=60)
    finally:
        for process in (master, slave, flood):
            if process is not None and process.poll() is None:
                process.kill()
    metrics = json.loads((out / "metrics.json").read_text())
    keys = (
        "cycles",
        "deadline_misses",
        "watchdog_trips",
        "packets_received",
        "packets_accepted",
        "link_p99_us",
    )
    return {
        "flood_per_s": rate,
        "flood_sent": sent,
        **{key: metrics[key] for key in keys},
        "rejected_by_reason": metrics["rejected_by_reason"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="teleop bench link", description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=2000, help="latency samples per transport")
    parser.add_argument("--flood", action="store_true", help="also a driven session, quiet and flooded")
    parser.add_argument("--flood-rate", type=float, default=20_000.0, help="forged datagrams per second")
    parser.add_argument("--flood-seconds", type=float, default=8.0, help="seconds of each driven session")
    parser.add_argument("--flood-pairs", type=int, default=2, help="quiet/flooded session pairs, alternated")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    results: dict = {"latency": latency(args.samples), "receive_cost": receive_cost()}
    print(f"one-way latency on loopback, {args.samples} samples each, interleaved (µs):")
    print(f"  {'transport':<30} {'median':>8} {'p99':>8} {'p99-med':>8} {'std':>8} {'lost':>5}")
    for row in results["latency"]:
        print(
            f"  {row['transport']:<30} {row['median_us']:8.1f} {row['p99_us']:8.1f} "
            f"{row['jitter_p99_minus_median_us']:8.1f} {row['std_us']:8.1f} {row['lost']:5d}"
        )
    print("what a received datagram costs the slave's poll (µs per datagram, batches of 64):")
    for row in results["receive_cost"]:
        print(f"  {row['datagram']:<45} median {row['median_us']:6.2f}   p99 {row['p99_us']:6.2f}")
    if args.flood:
        with tempfile.TemporaryDirectory() as workdir:
            rates = (0.0, args.flood_rate) * args.flood_pairs  # alternated: the machine's swings hit both
            runs = [driven_session(rate, args.flood_seconds, Path(workdir)) for rate in rates]
        floor = run_floor(args.flood_seconds, 0.3e-3, kind="spin")
        results["flood"] = runs
        results["machine_floor"] = dataclasses.asdict(floor)
        print(f"driven sessions of {args.flood_seconds:.0f} s, quiet and flooded from another address:")
        for run in runs:
            print("  " + ", ".join(f"{key} {value}" for key, value in run.items()))
        print(
            f"  machine floor (a paced loop spinning 300 µs a cycle, {args.flood_seconds:.0f} s): "
            f"{floor.deadline_misses} deadline misses in {floor.cycles} cycles, steal {floor.steal_s}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
