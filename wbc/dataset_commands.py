"""The dataset side of the ``teleop`` command line: the ``--dataset`` options of ``teleop sim`` and
``teleop slave``, ``teleop export LOG.mcap --dataset DIR`` and ``teleop dataset discard-last DIR``
(:mod:`wbc.record.dataset` writes the LeRobot v3.0 layout). Every refusal is one line, no traceback."""

from __future__ import annotations

import argparse
from pathlib import Path

from robots.errors import ConfigurationError

#: The signals a log must carry to become dataset frames.
DATASET_SIGNALS = (
    "t",
    "q",
    "dq",
    "q_ref",
    "ee_pos",
    "ee_rot",
    "target_pos",
    "target_rot",
    "wrench",
    "engaged",
)


def add_dataset_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dataset", type=Path, metavar="DIR", help="write or append to a LeRobot v3.0 dataset"
    )
    parser.add_argument("--task", help="the dataset's task string for these episodes")
    parser.add_argument(
        "--episodes",
        choices=("clutch", "run"),
        default="clutch",
        help="one episode per clutch engagement (default) or one for the whole run",
    )
    parser.add_argument(
        "--success",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="label the episodes a success (--success) or a failure (--no-success); default unlabelled",
    )
    parser.add_argument("--fps", type=int, default=30, help="dataset frame rate (default 30)")


def dataset_request(args: argparse.Namespace):
    """The ``--dataset`` options as a :class:`~wbc.record.dataset.DatasetRequest` (None without
    ``--dataset``); a bad option exits in one line."""
    if getattr(args, "dataset", None) is None:
        return None
    from wbc.record.dataset import DatasetRequest

    if args.task is None:
        raise ConfigurationError("--dataset needs --task TEXT (what the operator does in the episodes)")
    return DatasetRequest(args.dataset, args.task, args.episodes, args.success, args.fps)


def _print_dataset(root: Path) -> None:
    from wbc.record.dataset import load_info

    info = load_info(root)
    print(f"  episodes {info['total_episodes']}, frames {info['total_frames']} at {info['fps']} fps, "
          f"tasks {info['total_tasks']}")  # fmt: skip


def _export(args: argparse.Namespace) -> int:
    from sim.scenario import Scenario, ScenarioError, load_scenario
    from wbc.record.log import read_log
    from wbc.record.outputs import append_to_dataset

    request = dataset_request(args)
    if request is None:
        raise ConfigurationError("export needs --dataset DIR (and --task TEXT)")
    try:
        signals, metrics = read_log(args.log)
    except (OSError, ValueError) as error:
        raise ConfigurationError(f"{args.log}: not a readable log ({error})") from None
    if args.scenario is not None or "scenario" not in metrics:
        scenario = load_scenario(args.scenario)  # the scene to render: the log's own unless one is given
    else:
        try:
            scenario = Scenario.from_dict(metrics["scenario"])
        except ScenarioError as error:
            raise ScenarioError(f"{args.log}: its scenario is invalid: {error}") from None
    missing = sorted(set(DATASET_SIGNALS) - set(signals))
    if missing:
        raise ConfigurationError(f"{args.log}: the log lacks the signals {', '.join(missing)}")
    from robots.model import load_robot

    robot = load_robot(scenario.robot.model)
    root = append_to_dataset(request, signals, scenario.obstacles, robot=robot, objects=scenario.objects)
    print(f"exported {len(signals['t'])} cycles of {args.log} into the dataset {root}")
    _print_dataset(root)
    return 0


def _dataset(args: argparse.Namespace) -> int:
    from wbc.record.dataset import discard_last_episode

    episode = discard_last_episode(args.dir)
    print(f"discarded episode {episode} of {args.dir}")
    _print_dataset(args.dir)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """``teleop export`` and ``teleop dataset``."""
    export = sub.add_parser("export", help="convert a run's MCAP log into a LeRobot v3.0 dataset")
    export.add_argument("log", type=Path, help="log.mcap of a run (teleop sim or teleop slave)")
    export.add_argument(
        "--scenario",
        type=Path,
        help="the scene to render (default: the one the log carries, else the default)",
    )
    add_dataset_options(export)
    export.set_defaults(run=_export)

    dataset = sub.add_parser(
        "dataset", help="edit a LeRobot dataset: `discard-last` removes its last episode"
    )
    dataset.add_argument("action", choices=("discard-last",))
    dataset.add_argument("dir", type=Path, help="the dataset folder")
    dataset.set_defaults(run=_dataset)
