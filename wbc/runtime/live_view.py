"""The live view of a running slave: its options (``--live``), the scene around the arm, and opening it.

:func:`open_live` hands a slave station's live buffers (:func:`wbc.runtime.slave_station.live_signals`:
the measured and reference joints, the tool target and pose, the forces, the timings) to a
:class:`~wbc.record.live.LiveStream`, and describes the scene from the MuJoCo model the simulation
runs (or would run, for the real arm): each arm link's colour and the table and obstacle geoms, so
the viewer draws what MuJoCo simulates — not a second description kept in step by hand.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from robots.model import RobotModel
from wbc.control.settings import ControllerSettings
from wbc.record.live import DEFAULT_RATE_HZ, LOOPBACK, LiveScene, LiveStream, Primitive

_KINDS = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
}


@dataclass(frozen=True)
class LiveOptions:
    """``teleop … --live``: the stream rate (Hz), where to keep the stream as .rrd (None: nowhere), the
    address the viewer is served on (``--live-bind``; this host only by default), and where the page's
    address is announced."""

    rate_hz: float = DEFAULT_RATE_HZ
    rrd_path: Path | None = None
    host: str = LOOPBACK
    announce: Callable[[str], None] = lambda url: print(f"live view: open {url}", file=sys.stderr, flush=True)


def _primitive(model: mujoco.MjModel, g: int) -> Primitive | None:
    """Geom ``g`` as a live primitive at its model pose (None: a kind the viewer does not draw)."""
    kind = _KINDS.get(int(model.geom_type[g]))
    if kind is None:  # the floor plane: the viewer's grid stands for it
        return None
    w, x, y, z = (float(v) for v in model.geom_quat[g])
    return Primitive(
        name=model.geom(g).name.replace("/", "_") or f"geom_{g}",
        kind=kind,
        size=tuple(float(s) for s in model.geom_size[g]),
        pos=tuple(float(p) for p in model.geom_pos[g]),
        quat_xyzw=(x, y, z, w),
        rgba=tuple(float(c) for c in model.geom_rgba[g]),
    )


def live_urdf(robot: RobotModel, folder: Path) -> Path:
    """The arm's description as the viewer loads it, written into ``folder``: its URDF text less the
    ``<visual>`` elements (the viewer draws the collision shapes, in MuJoCo's colours)."""
    root = ET.fromstring(robot.arm.urdf)
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    path = folder / f"{robot.arm.name}.urdf"
    path.write_text(ET.tostring(root, encoding="unicode"))
    return path


def scene_from_model(
    model: mujoco.MjModel,
    robot: RobotModel,
    rotation: np.ndarray,
    force_scale: float,
    urdf: Path | None = None,
) -> LiveScene:
    """The live scene of a compiled :func:`sim.world.scene_spec` model of ``robot``, whose viewer URDF is
    ``urdf`` (default its committed one): the URDF's links in their MuJoCo colours, every world geom but
    the floor plane (the table and the obstacles), and the objects' shapes (bodies ``object/<name>``, in
    the order of their poses)."""
    link_rgba: dict[str, tuple[float, float, float, float]] = {}
    primitives, objects = [], []
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        if model.body(body).name.startswith("object/"):
            primitive = _primitive(model, g)
            if primitive is not None:
                objects.append(
                    dataclasses.replace(primitive, pos=(0.0, 0.0, 0.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0))
                )
        elif body != 0:
            link_rgba.setdefault(model.body(body).name, tuple(float(c) for c in model.geom_rgba[g]))
        else:
            primitive = _primitive(model, g)
            if primitive is not None:
                primitives.append(primitive)
    return LiveScene(
        urdf=urdf if urdf is not None else robot.urdf_path,
        joint_names=robot.arm.joint_names if robot.arm is not None else tuple(robot.model.names[1:]),
        link_rgba=link_rgba,
        primitives=tuple(primitives),
        objects=tuple(objects),
        rotation=tuple(float(v) for v in np.asarray(rotation).ravel()),
        force_scale=float(force_scale),
    )


def open_live(
    options: LiveOptions,
    signals: Mapping[str, np.ndarray],
    robot: RobotModel,
    settings: ControllerSettings,
    model: mujoco.MjModel,
    loop_us: Callable[[], float],
    cycles: int | None = None,
) -> LiveStream:
    """Start the live view of ``signals`` (every :data:`~wbc.record.live.LIVE_SIGNALS` name but
    ``loop_us``: live buffers), ``robot`` in the scene of ``model`` with the controller's rotation and
    force scale, announce its address and return it; ``loop_us()`` is the previous loop iteration's work
    (µs), ``cycles`` the run's length if known."""
    with tempfile.TemporaryDirectory(prefix="wbc-live-") as folder:  # read by the viewer before it is ready
        urdf = live_urdf(robot, Path(folder)) if robot.arm is not None else None
        scene = scene_from_model(model, robot, settings.retarget.rotation_matrix, settings.force.scale, urdf)
        stream = LiveStream(
            scene,
            signals,
            settings.dt,
            scalars={"loop_us": loop_us},
            rate_hz=options.rate_hz,
            cycles=cycles,
            rrd_path=options.rrd_path,
            host=options.host,
        )
    options.announce(stream.url)
    return stream
