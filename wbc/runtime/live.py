"""The live view's hook into the running system: what a slave station shows, and the scene around it.

:func:`open_live` binds a :class:`~wbc.runtime.session.SlaveStation`'s live buffers (the measured
and reference joints, the tool target and pose, the forces, the timings) to a
:class:`~wbc.record.live.LiveStream`, and describes the scene from the MuJoCo model the simulation
runs (or would run, for the real arm): each arm link's colour and the table and obstacle geoms, so
the viewer draws what MuJoCo simulates — not a second description kept in step by hand.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from robots.model import RobotModel, load_robot
from wbc.record.live import DEFAULT_RATE_HZ, LOOPBACK, LiveScene, LiveStream, Primitive

if TYPE_CHECKING:
    from wbc.runtime.session import SlaveStation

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
    rotation: np.ndarray,
    force_scale: float,
    robot: RobotModel | None = None,
    urdf: Path | None = None,
) -> LiveScene:
    """The live scene of a compiled :func:`sim.world.scene_spec` model of ``robot`` (default the
    A-2085-06), whose viewer URDF is ``urdf`` (default its committed one): the URDF's links in their
    MuJoCo colours, every world geom but the floor plane (the table and the obstacles), and the objects'
    shapes (bodies ``object/<name>``, in the order of their poses)."""
    robot = robot if robot is not None else load_robot()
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
        joint_names=robot.arm.joint_names,
        link_rgba=link_rgba,
        primitives=tuple(primitives),
        objects=tuple(objects),
        rotation=tuple(float(v) for v in np.asarray(rotation).ravel()),
        force_scale=float(force_scale),
    )


def open_live(
    options: LiveOptions,
    station: SlaveStation,
    model: mujoco.MjModel,
    contact_force: np.ndarray | None,
    loop_us: Callable[[], float],
    cycles: int | None = None,
) -> LiveStream:
    """Start the live view of ``station`` (its controller's buffers, its backend's state), announce its
    address and return it; ``contact_force`` is the true contact force buffer (None on real hardware),
    ``loop_us()`` the previous loop iteration's work (µs), ``cycles`` the run's length if known."""
    controller = station.controller
    out = controller.output
    state = station.state  # the backend refills this same object every cycle
    backend = station.backend
    objects = getattr(backend, "object_pos", None)
    signals = {
        "q": state.q,
        "q_ref": controller.joint_reference.reference.q,
        "target_pos": out.target_position,
        "target_rot": out.target_rotation,
        "ee_pos": out.tool_position,
        "contact_force": contact_force if contact_force is not None else np.full(3, np.nan),
        "wrench_force": out.wrench[:3],
        "master_force": out.master_force,
        "engaged": out.flags[0:1],
        "hold": out.flags[1:2],
        "cycle_us": out.compute_us,
    }
    if objects is not None and len(objects):
        signals["objects_pos"], signals["objects_rot"] = backend.object_pos, backend.object_rot
    settings = controller.settings
    robot = controller.robot
    with tempfile.TemporaryDirectory(prefix="wbc-live-") as folder:  # read by the viewer before it is ready
        urdf = live_urdf(robot, Path(folder)) if robot.arm is not None else None
        scene = scene_from_model(model, settings.retarget.rotation_matrix, settings.force.scale, robot, urdf)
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
