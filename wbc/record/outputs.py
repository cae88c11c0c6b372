"""What a run leaves in its output folder, written in one place for every kind of run.

- :func:`prepare_outputs`, before a session: refuse what could not be written after it.
- :func:`write_outputs`, after it: ``metrics.json``, the four plots (a slave's run, if asked), and
  ``log.mcap`` — the recorded signals and, as its ``/metrics`` message, the metrics with what the run
  was (``about``: the force scale and rotation it ran with, its scenario or arm config), so that the
  log alone can be re-plotted or exported; then the recording's stream (:data:`RECORDING`) goes, the
  log holding it now.
- :func:`append_to_dataset`: the run as new episodes of a LeRobot dataset.

The simulated session, ``teleop slave`` and ``teleop master`` all write through here.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots.model import DEFAULT_ROBOT, RobotModel, arm_facts
from robots.obstacles import Obstacle
from wbc.record.log import write_log
from wbc.record.plots import plot_run
from wbc.record.recorder import layout_path

if TYPE_CHECKING:
    from sim.objects import SceneObject
    from wbc.record.dataset import DatasetRequest

#: The stream of recorded cycles in the output folder while a run lasts (log.mcap replaces it).
RECORDING = "recording.f64"


def prepare_outputs(
    dataset: DatasetRequest | None, video: bool = False, robot: RobotModel | None = None
) -> None:
    """Before a session: refuse a dataset it could not be appended to (another rate, or features: another
    arm's, ``robot``'s by default the default arm: DatasetError, one line) and make sure its pictures
    can be rendered here (a dataset's, ``video``'s: OffscreenUnavailable, one line saying what to
    install), so that no session is recorded only to be refused at its end."""
    if dataset is None and not video:
        return
    from sim.render import CAMERAS, check_offscreen

    if dataset is not None:
        for_arm(dataset, robot).check(CAMERAS)
        check_offscreen(dataset.width, dataset.height)
    else:
        check_offscreen()


def write_outputs(
    out_dir: Path,
    signals: dict[str, np.ndarray],
    metrics: dict,
    about: Mapping[str, object] | None = None,
    plot_period: float | None = None,
) -> dict[str, Path]:
    """``metrics.json`` and ``log.mcap`` (its ``/metrics`` message ``metrics | about``) into ``out_dir``,
    with ``plot_period`` (s, the control period) the four plots between them, drawn with the force
    scale and rotation ``about`` gives, as ``teleop replay LOG`` re-plots the log; then remove the
    recording's stream. Returns the paths written, by name."""
    out_dir.mkdir(parents=True, exist_ok=True)
    about = dict(about or {})
    paths = {"metrics": out_dir / "metrics.json", "log": out_dir / "log.mcap"}
    paths["metrics"].write_text(json.dumps(metrics, indent=2) + "\n")
    if plot_period is not None:
        rotation = np.array(about["rotation"]).reshape(3, 3)
        for path in plot_run(signals, out_dir, about["force_scale"], rotation, plot_period, metrics):
            paths[path.stem] = path
    write_log(paths["log"], signals, metrics | about)
    (out_dir / RECORDING).unlink(missing_ok=True)  # log.mcap holds it now (the signals stay mapped)
    layout_path(out_dir / RECORDING).unlink(missing_ok=True)
    return paths


def for_arm(request: DatasetRequest, robot: RobotModel | None) -> DatasetRequest:
    """``request`` for a recording of ``robot`` (None: the default arm): its features' names."""
    from wbc.record.dataset import Schema

    arm = robot.arm if robot is not None and robot.arm is not None else arm_facts(DEFAULT_ROBOT)
    return dataclasses.replace(request, schema=Schema.of(arm))


def append_to_dataset(
    request: DatasetRequest,
    signals: dict[str, np.ndarray],
    obstacles: tuple[Obstacle, ...],
    log: Path | None = None,
    robot: RobotModel | None = None,
    objects: tuple[SceneObject, ...] = (),
) -> Path:
    """Append a recorded run of ``robot`` (None: the default arm) to a LeRobot dataset, its pictures
    rendered from the recorded joint positions, objects' poses and fingers' opening in the scene of
    ``obstacles`` and ``objects`` (:class:`sim.render.CameraRig`), after the run. If the append fails to
    write (a full disk) the dataset is as it was, and the error names ``log``, the run's MCAP log, from
    which ``teleop export`` can append it later."""
    from sim.render import CameraRig
    from wbc.record.dataset_edit import DatasetWriteError

    request = for_arm(request, robot)
    cameras = CameraRig(obstacles, request.width, request.height, robot=robot, objects=objects)
    try:
        return request.append(signals, cameras)
    except DatasetWriteError as error:
        if log is None or not log.exists():
            raise
        raise DatasetWriteError(
            f"{error}; the run is kept in {log} (teleop export {log} --dataset {request.root} appends it)"
        ) from error
    finally:
        cameras.close()
