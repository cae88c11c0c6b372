"""The ``teleop`` command line: simulated sessions, split master/slave processes, benchmarks, replay."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from robots.errors import ConfigurationError, TeleopError
from sim.headless import choose_gl

if TYPE_CHECKING:
    from wbc.runtime.live_view import LiveOptions

from wbc.dataset_commands import add_commands, add_dataset_options, dataset_request

DEFAULT_OUT = Path("out")
KEY_ENV = "WBC_TELEOP_KEY"
LIVE_HELP = "stream the arm, target, forces and timings to a browser (prints the http:// address to open)"

HEADLINE = (
    "position_rms_mm",
    "position_max_mm",
    "orientation_rms_deg",
    "max_engage_jump_mm",
    "max_joint_speed_ratio",
    "max_joint_accel_ratio",
    "max_torque_ratio",
    "joint_limit_violations",
    "min_obstacle_distance_mm",
    "min_self_distance_mm",
    "max_contact_force_n",
    "max_master_force_n",
    "force_reflection_rms_error_n",
    "tracking_delay_ms",
    "contact_breaks",
    "contact_force_cv",
    "impact_ratio",
    "master_force_cv",
    "cycle_median_us",
    "cycle_p99_us",
    "deadline_misses",
    "packets_received",
    "packets_rejected",
    "watchdog_trips",
)


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _link(args: argparse.Namespace, master: bool):
    """The key and the link options of ``teleop master``/``teleop slave`` (wbc.link.keys: fail closed)."""
    from wbc.link.keys import (
        LinkConfigError,
        check_exposure,
        check_zenoh_key,
        load_key,
        refuse_key_argument,
    )
    from wbc.link.transports import LinkOptions
    from wbc.link.zenoh_link import endpoint_host

    if args.key is not None:
        refuse_key_argument()
    key = load_key(args.key_file)
    listen, connect = tuple(args.listen or ()), tuple(args.connect or ())
    if args.link == "udp":
        if master and args.to is None:
            raise LinkConfigError("--to HOST:PORT: the slave's address is needed over UDP")
        if connect or (master and listen):
            raise LinkConfigError("--connect (and a master's --listen) are Zenoh endpoints: add --link zenoh")
        if not master and len(listen) > 1:
            raise LinkConfigError("--listen: one HOST:PORT over UDP")
        try:
            address = args.to if master else _address(listen[0] if listen else "127.0.0.1:47000")
        except argparse.ArgumentTypeError as error:
            raise LinkConfigError(f"--listen: {error}") from None
        hosts = [("--to" if master else "--listen", address[0])]
        options = LinkOptions("udp", address, remote=args.remote)
    else:
        if master and args.to is not None:
            raise LinkConfigError("--to is the UDP address; over Zenoh give --connect or --listen endpoints")
        if not listen and not connect:
            listen = () if master else ("tcp/127.0.0.1:7447",)
            connect = ("tcp/127.0.0.1:7447",) if master else ()
        hosts = []
        for option, endpoints in (("--listen", listen), ("--connect", connect)):
            for endpoint in endpoints:
                try:
                    hosts.append((option, endpoint_host(endpoint)))
                except ValueError as error:
                    raise LinkConfigError(f"{option}: {error}") from None
        options = LinkOptions("zenoh", listen=listen, connect=connect, remote=args.remote)
    warnings = {check_exposure(option, host, key, args.insecure) for option, host in hosts}
    if args.link == "zenoh":
        warnings.add(check_zenoh_key(key, args.insecure))
    for warning in sorted(w for w in warnings if w):
        print(warning, file=sys.stderr)
    return key, options


def _scenario(args: argparse.Namespace):
    """The scenario named on the command line (None: the packaged one), its controller settings
    checked at once, so a bad setting stops the run before anything starts (the file named)."""
    from sim.scenario import load_scenario
    from wbc.runtime.slave_station import controller_settings

    scenario = load_scenario(args.scenario, getattr(args, "robot", None))
    try:
        controller_settings(scenario)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{args.scenario or 'the packaged scenario'}: {exc}") from None
    return scenario


def _print_metrics(metrics: dict, paths: dict[str, Path]) -> None:
    width = max(len(k) for k in HEADLINE)
    for key in HEADLINE:
        value = metrics.get(key)
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"  {key:<{width}}  {shown}")
    print("outputs:")
    for name, path in paths.items():
        print(f"  {name:<12s} {path}")


def _live(args: argparse.Namespace, out: Path | None) -> LiveOptions | None:
    """The live view's options when ``--live`` was given (the stream is also kept as OUT/live.rrd)."""
    if not getattr(args, "live", False):
        return None
    from wbc.runtime.live_view import LiveOptions

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    from wbc.link.keys import is_loopback

    if not is_loopback(args.live_bind):
        watch = "anyone who reaches this host can watch the session"
        print(f"teleop: warning: --live-bind {args.live_bind}: {watch}", file=sys.stderr)
    return LiveOptions(rrd_path=out / "live.rrd" if out is not None else None, host=args.live_bind)


def _sim(args: argparse.Namespace) -> int:
    from wbc.runtime.session import run_sim

    out = args.out
    run = run_sim(
        _scenario(args),
        out,
        fast=args.fast,
        viewer=args.viewer,
        video=args.video,
        progress=not args.quiet,
        dataset=dataset_request(args),
        live=_live(args, out),
    )
    if getattr(args, "live", False) and out is not None:
        run.paths["live"] = out / "live.rrd"
    mode = "unpaced" if args.fast else "paced in real time at 1 kHz"
    print(f"simulated teleoperation session ({mode}), {run.metrics['duration_s']:.1f} s:")
    _print_metrics(run.metrics, run.paths)
    return 0


def _demo(args: argparse.Namespace) -> int:
    args.scenario, args.fast, args.viewer, args.video, args.quiet = None, False, False, False, False
    args.dataset = None
    return _sim(args)


def _master(args: argparse.Namespace) -> int:
    from wbc.runtime.remote import run_master

    key, link = _link(args, master=True)
    if not (math.isfinite(args.feedback_timeout) and args.feedback_timeout > 0):
        from wbc.link.keys import LinkConfigError

        raise LinkConfigError(
            f"--feedback-timeout: must be a positive number of seconds, got {args.feedback_timeout}"
        )
    result = run_master(
        _scenario(args),
        args.to,
        args.device,
        key,
        args.lib,
        args.duration,
        args.remote,
        link=link,
        feedback_timeout=args.feedback_timeout,
        out_dir=args.out,
    )
    print(json.dumps(result, indent=2))
    return 0


def _slave(args: argparse.Namespace) -> int:
    from wbc.runtime.remote import run_slave

    key, link = _link(args, master=False)
    if args.backend == "hebi" and args.robot is not None:
        raise ConfigurationError("--robot names a simulated arm: the real arm is the one --config describes")
    if args.backend == "hebi" and args.scenario is not None:
        raise ConfigurationError(
            "teleop slave --backend hebi reads the real cell from --config (a scenario is a simulation)"
        )
    if args.backend == "mujoco" and args.config is not None:
        raise ConfigurationError("--config describes the real arm: use it with --backend hebi")
    arm_config = None
    if args.backend == "hebi":
        from wbc.runtime.arm_config import load_arm_config

        arm_config = load_arm_config(args.config)
    metrics = run_slave(
        _scenario(args),
        link.address,
        args.backend,
        key,
        args.out,
        args.duration,
        args.remote,
        link=link,
        dataset=dataset_request(args),
        live=_live(args, args.out),
        arm_config=arm_config,
    )
    print(json.dumps(metrics, indent=2))
    if args.out is not None:
        print(f"metrics: {args.out / 'metrics.json'}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.which == "ik":
        from wbc.bench.ik import main as bench_main
    elif args.which == "link":
        from wbc.bench.link import main as bench_main
    elif args.which == "memory":
        from wbc.bench.memory import main as bench_main
    elif args.which == "recorder":
        from wbc.bench.recorder import main as bench_main
    elif args.which == "live":
        from wbc.bench.live import main as bench_main
    else:
        from wbc.bench.cycle import main as bench_main
    return bench_main(args.rest)


def _replay_to(args: argparse.Namespace) -> int:
    """``teleop replay LOG --to mujoco|hebi``: play the log's joint references on an arm."""
    from robots.model import load_robot
    from wbc.runtime.replay import replay_to

    out = args.out if args.out is not None else args.log.parent / "replay"
    scenario = _scenario(args) if args.scenario is not None else None
    arm_config = None
    if args.to == "hebi":
        from wbc.runtime.arm_config import load_arm_config

        arm_config = load_arm_config(args.config)
    result = replay_to(
        args.log,
        args.to,
        out,
        load_robot(),
        paced=not args.fast,
        ease_scale=args.ease_scale,
        scenario=scenario,
        arm_config=arm_config,
    )
    m = result.metrics
    how = "stopped by signal" if m["stopped_by_signal"] else "recording done"
    print(
        f"replayed {m['played_cycles']} of {m['recording_cycles']} cycles on {args.to} ({how}); "
        f"ease-in {m['ease_in_s'] if m['ease_in_s'] is None else round(m['ease_in_s'], 3)} s, "
        f"braked to rest in {m['brake_s']:.3f} s, then held and released"
    )
    print(json.dumps(m, indent=2))
    return 0


def _replay(args: argparse.Namespace) -> int:
    if args.to is not None:
        return _replay_to(args)
    from wbc.record.log import read_log
    from wbc.record.plots import plot_run

    signals, metrics = read_log(args.log)
    if "q" not in signals:
        raise ConfigurationError(f"{args.log} is a master's log (no arm signals): nothing to re-plot")
    out = args.out if args.out is not None else args.log.parent / "replay"
    out.mkdir(parents=True, exist_ok=True)
    import numpy as np

    rotation = np.array(metrics.get("rotation", np.eye(3).ravel())).reshape(3, 3)
    period = float(np.median(np.diff(signals["t"][:, 0]))) if len(signals["t"]) > 1 else 1e-3
    paths = plot_run(signals, out, float(metrics.get("force_scale", 1.0)), rotation, period, metrics)
    print(f"replayed {len(signals['t'])} cycles from {args.log}")
    _print_metrics(metrics, {p.stem: p for p in paths})
    return 0


def _models(args: argparse.Namespace) -> int:
    from wbc.bench.models import main

    return main(args.configs, args.robot)


def _link_arguments(parser: argparse.ArgumentParser, master: bool) -> None:
    """The link options both remote halves share (docs/link.md)."""
    parser.add_argument("--link", choices=("udp", "zenoh"), default="udp", help="transport (default udp)")
    listen_help = (
        "Zenoh endpoint to listen on (repeatable)"
        if master
        else "UDP HOST:PORT to bind (default 127.0.0.1:47000), or with --link zenoh an endpoint such as "
        "tcp/127.0.0.1:7447 (repeatable; default tcp/127.0.0.1:7447)"
    )
    parser.add_argument("--listen", action="append", metavar="ADDRESS", help=listen_help)
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/slave-host:7447 (repeatable"
        + ("; default tcp/127.0.0.1:7447)" if master else ")"),
    )
    parser.add_argument(
        "--key-file",
        type=Path,
        metavar="PATH",
        help=f"file holding the shared key, >= 16 bytes (else ${KEY_ENV})",
    )
    parser.add_argument("--key", help=argparse.SUPPRESS)  # refused with a pointer (wbc.link.keys)
    parser.add_argument(
        "--insecure", action="store_true", help="allow a non-loopback address without a key (warned)"
    )
    parser.add_argument("--remote", action="store_true", help="peer on another host: ages from round trips")


def _robot_argument(parser: argparse.ArgumentParser) -> None:
    """``--robot NAME``: the arm, in place of the scenario's ``robot.model`` (robots.model.robot_names)."""
    parser.add_argument(
        "--robot",
        metavar="NAME",
        help="the arm by name (the scenario's robot.model, else the A-2085-06; a wrong name lists them)",
    )


def _live_arguments(parser: argparse.ArgumentParser) -> None:
    """``--live`` and where its viewer is served (docs/live_view.md)."""
    parser.add_argument("--live", action="store_true", help=LIVE_HELP)
    parser.add_argument(
        "--live-bind",
        default="127.0.0.1",
        metavar="ADDRESS",
        help="with --live: the address the viewer is served on (default 127.0.0.1: this host only)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="teleop",
        description="Whole-arm 6-DOF teleoperation: Geomagic Touch (or its simulated twin) -> QP IK -> "
        "torque layer -> HEBI A-2085-06 (or its MuJoCo twin), with force reflection.",
    )
    parser.add_argument(
        "--debug", action="store_true", help="let errors out with their traceback instead of one line"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser(
        "demo", help="the default simulated session, paced, outputs in out/demo (make demo)"
    )
    demo.add_argument(
        "--out", type=Path, default=DEFAULT_OUT / "demo", help="output folder (default out/demo)"
    )
    demo.set_defaults(run=_demo)

    sim = sub.add_parser("sim", help="simulated Touch -> controller -> MuJoCo arm over loopback UDP")
    sim.add_argument("--scenario", type=Path, help="scenario JSON (default: the packaged default scenario)")
    sim.add_argument("--out", type=Path, default=DEFAULT_OUT / "sim", help="output folder (default out/sim)")
    sim.add_argument("--viewer", action="store_true", help="open MuJoCo's viewer (only if a display exists)")
    sim.add_argument(
        "--video", action="store_true", help="render the run offscreen (MP4 with ffmpeg, else PNGs)"
    )
    sim.add_argument(
        "--fast",
        action="store_true",
        help="run unpaced, as fast as the machine allows, master and slave in one loop (reproducible); "
        "paced runs put the simulated Touch in a process of its own",
    )
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    _robot_argument(sim)
    add_dataset_options(sim)
    _live_arguments(sim)
    sim.set_defaults(run=_sim)

    master = sub.add_parser("master", help="the master side alone, sending to a slave process")
    master.add_argument("--device", choices=("touch", "sim"), default="sim", help="real Touch or simulated")
    master.add_argument("--to", type=_address, metavar="HOST:PORT", help="the slave's address (UDP)")
    master.add_argument("--scenario", type=Path, help="scenario JSON (operator script and retargeting)")
    _link_arguments(master, master=True)
    master.add_argument(
        "--feedback-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="give up (exit status 1) after this many seconds without the slave's feedback (default 5)",
    )
    master.add_argument("--lib", help="path to libHD.so (default: $WBC_LIBHD, then the system library)")
    master.add_argument("--duration", type=float, help="seconds to run (default: the scenario's, or forever)")
    master.add_argument("--out", type=Path, help="write metrics.json and log.mcap (every cycle) here on exit")
    master.set_defaults(run=_master)

    slave = sub.add_parser("slave", help="the controller and the arm, serving a master process")
    slave.add_argument(
        "--backend", choices=("mujoco", "hebi"), default="mujoco", help="simulated or real arm"
    )
    slave.add_argument("--out", type=Path, help="write metrics.json (with the packet counters) here on exit")
    slave.add_argument("--scenario", type=Path, help="scenario JSON (obstacles, retargeting, controller)")
    slave.add_argument(
        "--config",
        type=Path,
        help="with --backend hebi: the arm's config JSON (HEBI names, gains, workspace, obstacles, "
        "controller; default: the packaged kit on its table)",
    )
    slave.add_argument("--duration", type=float, help="seconds to run (default: until SIGINT/SIGTERM)")
    _robot_argument(slave)
    _link_arguments(slave, master=False)
    add_dataset_options(slave)
    _live_arguments(slave)
    slave.set_defaults(run=_slave)

    bench = sub.add_parser(
        "bench",
        help="benchmarks: `ik` (QP IK vs placo/pink/mink), `cycle` (full cycle), `link` (UDP vs Zenoh), "
        "`memory` (RSS slope of a long paced run), `recorder` (what recording costs the paced loop) or "
        "`live` (what the live view costs)",
    )
    bench.add_argument("which", choices=("ik", "cycle", "link", "memory", "recorder", "live"))
    bench.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see its --help)")
    bench.set_defaults(run=_bench)

    replay = sub.add_parser(
        "replay", help="re-plot a run from its MCAP log, or (--to) play its joint references on an arm"
    )
    replay.add_argument("log", type=Path, help="log.mcap of a run")
    replay.add_argument(
        "--out", type=Path, help="folder for the plots or the replay's log (default: LOG's folder/replay)"
    )
    replay.add_argument(
        "--to",
        choices=("mujoco", "hebi"),
        help="play q_ref on this arm: a slow ease-in to the first pose, then the recording; SIGINT brakes",
    )
    replay.add_argument(
        "--scenario", type=Path, help="with --to mujoco: the world and start pose (default scenario)"
    )
    replay.add_argument(
        "--config", type=Path, help="with --to hebi: the arm's config JSON (default: the packaged one)"
    )
    replay.add_argument(
        "--ease-scale",
        type=float,
        default=0.2,
        help="share of the arm's velocity/acceleration/jerk limits the ease-in uses (default 0.2)",
    )
    replay.add_argument("--fast", action="store_true", help="with --to mujoco: unpaced, as fast as possible")
    replay.set_defaults(run=_replay)

    add_commands(sub)

    models = sub.add_parser("models", help="model cross-check table (Pinocchio vs MuJoCo vs HEBI)")
    models.add_argument("--configs", type=int, default=50, help="random configurations (default 50)")
    models.add_argument("--robot", metavar="NAME", help="the arm by name (default the A-2085-06)")
    models.set_defaults(run=_models)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``teleop`` command. An error raised on purpose (:class:`robots.errors.TeleopError`) is one
    line ``teleop: error: …`` and exit status 2 for bad input (a ConfigurationError), 1 for a failure
    at run time; ``--debug`` lets it out with its traceback instead."""
    args = build_parser().parse_args(argv)
    choose_gl()  # before anything imports MuJoCo: a headless machine renders with EGL or OSMesa
    try:
        return args.run(args)
    except TeleopError as error:
        if args.debug:
            raise
        print(f"teleop: error: {error}", file=sys.stderr)
        return 2 if isinstance(error, ConfigurationError) else 1
    except KeyboardInterrupt:  # SIGINT before a run's loop took it over (set-up) or during a second one
        if args.debug:
            raise
        print("teleop: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
