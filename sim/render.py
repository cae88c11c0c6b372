"""Offscreen pictures of a MuJoCo world: PNG frames, or an MP4 when ``ffmpeg`` is on PATH; and the
dataset's cameras (:class:`CameraRig`): a fixed scene camera and a wrist camera on the flange.

Rendering uses :class:`mujoco.Renderer`, which needs an OpenGL context: on a machine without a display
``MUJOCO_GL`` must name a headless platform before MuJoCo is imported (the ``teleop`` command picks one:
:mod:`sim.headless`). A renderer that cannot be made is one line, :class:`OffscreenUnavailable`,
saying what to install; :func:`check_offscreen` finds out before a session whose pictures need it.
"""

from __future__ import annotations

import math
import os
import shutil
import struct
import subprocess
import zlib
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from robots.errors import DeviceUnavailableError
from robots.model import RobotModel, load_robot
from robots.obstacles import Obstacle
from sim.headless import INSTALL_HINT
from sim.objects import SceneObject
from sim.world import scene_spec


class OffscreenUnavailable(DeviceUnavailableError):
    """MuJoCo cannot render offscreen here (no display, no working headless OpenGL platform)."""


def offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """``mujoco.Renderer(model, height, width)``, or OffscreenUnavailable (one line) naming the platform
    and what to install."""
    try:
        return mujoco.Renderer(model, height, width)
    except (mujoco.FatalError, ImportError, RuntimeError, OSError) as error:
        platform = os.environ.get("MUJOCO_GL") or "unset: GLFW, which needs a display"
        first = next(iter(str(error).splitlines()), "") or type(error).__name__
        raise OffscreenUnavailable(
            f"cannot render offscreen (MUJOCO_GL {platform}): {first}; {INSTALL_HINT}"
        ) from None


def check_offscreen(width: int = 320, height: int = 240) -> None:
    """Render one picture of an empty model, or raise OffscreenUnavailable: before a session whose
    dataset or video needs pictures, so that it is not recorded only to fail at its end."""
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
    model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    renderer = offscreen_renderer(model, height, width)
    try:
        renderer.render()
    finally:
        renderer.close()


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an H×W×3 uint8 image as an 8-bit RGB PNG (zlib-compressed, no filtering)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_png needs an H×W×3 uint8 array, got {rgb.dtype} {rgb.shape}")
    height, width, _ = rgb.shape
    rows = np.zeros((height, 1 + 3 * width), dtype=np.uint8)  # filter byte 0 per row
    rows[:, 1:] = rgb.reshape(height, -1)

    def chunk(tag: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + tag + payload + struct.pack(">I", zlib.crc32(tag + payload))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
    Path(path).write_bytes(data + chunk(b"IEND", b""))


def default_camera() -> mujoco.MjvCamera:
    """A free camera looking at the A-2085-06's workspace from the front left, slightly above."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (0.3, 0.0, 0.15)
    camera.distance = 1.7
    camera.azimuth = 145.0
    camera.elevation = -25.0
    return camera


#: How much of the picture's height the framed workspace fills (the rest is margin).
FRAME_FILL = 0.85


def framing_camera(model: mujoco.MjModel, data: mujoco.MjData, bodies: Sequence[int]) -> mujoco.MjvCamera:
    """:func:`default_camera`'s view turned on the workspace at ``data``'s pose: the bounding box of the
    geoms of ``bodies`` (the arm, the objects), each geom by its bounding sphere, seen whole from the
    distance at which the box's bounding sphere of radius R fills :data:`FRAME_FILL` of the picture's
    height, d = R / (FRAME_FILL · tan(fovy / 2))."""
    chosen = set(bodies)
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in chosen]
    centres, radii = data.geom_xpos[geoms], model.geom_rbound[geoms]
    low, high = (centres - radii[:, None]).min(axis=0), (centres + radii[:, None]).max(axis=0)
    camera = default_camera()
    camera.lookat[:] = (low + high) / 2
    half_fov = math.radians(model.vis.global_.fovy) / 2
    camera.distance = float(np.linalg.norm(high - low) / 2 / (FRAME_FILL * math.tan(half_fov)))
    return camera


class FrameRecorder:
    """Records a world at ``fps`` frames per *simulated* second into ``out_dir``.

    ``video=None`` picks an MP4 (``out_dir/<name>.mp4``, H.264 through ``ffmpeg``) when ``ffmpeg`` is on
    PATH, else PNG frames (``out_dir/<name>_00000.png`` …); :attr:`paths` lists what was written.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        out_dir: Path,
        name: str = "frame",
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        camera: mujoco.MjvCamera | None = None,
        video: bool | None = None,
    ) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.fps = float(fps)
        self.camera = camera if camera is not None else default_camera()
        self.renderer = offscreen_renderer(model, height, width)
        self.video = shutil.which("ffmpeg") is not None if video is None else video
        if self.video and shutil.which("ffmpeg") is None:
            raise ValueError("video=True needs ffmpeg on PATH")
        self.paths: list[Path] = []
        self.frames = 0
        self._next_time = -math.inf
        self._ffmpeg: subprocess.Popen | None = None
        if self.video:
            path = self.out_dir / f"{name}.mp4"
            self._ffmpeg = subprocess.Popen(
                ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
                 "-s", f"{width}x{height}", "-r", f"{fps}", "-i", "-",
                 "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(path)],
                stdin=subprocess.PIPE,
            )  # fmt: skip
            self.paths.append(path)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The current picture (H×W×3 uint8; the renderer's buffer, valid until the next render)."""
        self.renderer.update_scene(data, self.camera)
        return self.renderer.render()

    def capture(self, data: mujoco.MjData) -> bool:
        """Record a frame if 1/fps of simulated time has passed since the last one; True if it did."""
        if data.time < self._next_time:
            return False
        self._next_time = data.time + 1.0 / self.fps - 1e-9
        image = self.render(data)
        if self._ffmpeg is not None:
            self._ffmpeg.stdin.write(image.tobytes())
        else:
            path = self.out_dir / f"{self.name}_{self.frames:05d}.png"
            write_png(path, image)
            self.paths.append(path)
        self.frames += 1
        return True

    def close(self) -> list[Path]:
        """Finish the video (if any), free the renderer, and return the written paths."""
        if self._ffmpeg is not None:
            self._ffmpeg.stdin.close()
            if self._ffmpeg.wait() != 0:
                raise RuntimeError(f"ffmpeg failed writing {self.paths[0]}")
            self._ffmpeg = None
        self.renderer.close()
        return self.paths


#: The dataset's cameras, in the order of their features.
CAMERAS = ("scene", "wrist")
#: Wrist camera on the flange (the arm's ``ee_frame``, m, flange axes) of an arm with a ball: 8 cm to the
#: side of the tool axis and 3 cm behind the flange, looking at a point 15 cm beyond the tool tip on the
#: tool axis — the tip at the top of the picture, what it approaches below it.
WRIST_CAMERA_POS = (0.0, 0.08, -0.03)
WRIST_CAMERA_LOOK_BEYOND_M = 0.15
WRIST_CAMERA_FOVY_DEG = 70.0
#: With a gripper it looks across the fingers instead, at the tool point between the fingertips (where a
#: grasped object sits): from this far off the tool axis (m), square to the fingers' travel, and this far
#: out along the tool axis from the flange (m), so both fingers, the object and what lies below are seen.
GRIPPER_CAMERA_OFFSET_M = 0.15
GRIPPER_CAMERA_ALONG_M = 0.03


def look_at_quat(position: Sequence[float], target: Sequence[float], up: Sequence[float]) -> np.ndarray:
    """The quaternion (w, x, y, z) of a MuJoCo camera at ``position`` looking at ``target`` with image
    up toward ``up`` (all in the parent frame): a camera looks along its −z, image up is its +y."""
    forward = np.asarray(target, float) - np.asarray(position, float)
    z = -forward / np.linalg.norm(forward)
    x = np.cross(np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, z]).reshape(-1))
    return quat


def add_wrist_camera(spec: mujoco.MjSpec, robot: RobotModel | None = None) -> None:
    """Add the wrist camera (named ``wrist``) to the flange body of a scene spec of ``robot`` (default the
    A-2085-06): the constants above say where it looks."""
    robot = robot if robot is not None else load_robot()
    arm = robot.arm
    tool = _tool_in_flange(robot)
    axis = tool.rotation[:, 2]  # the tool axis, flange frame
    if arm.gripper is None:
        position = np.array(WRIST_CAMERA_POS)
        target = tool.translation + WRIST_CAMERA_LOOK_BEYOND_M * axis
    else:
        closing = _finger_axis(spec.compile(), robot)
        side = np.cross(axis, closing)
        side /= np.linalg.norm(side)
        position = GRIPPER_CAMERA_OFFSET_M * side + GRIPPER_CAMERA_ALONG_M * axis
        target = tool.translation
    camera = spec.body(arm.ee_frame).add_camera(name="wrist")
    camera.pos = position
    camera.quat = look_at_quat(position, target, up=-axis)
    camera.fovy = WRIST_CAMERA_FOVY_DEG


def _tool_in_flange(robot: RobotModel):
    """The tool frame's placement in the flange frame (rigid: no driven joint between them)."""
    import pinocchio as pin

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.array(robot.arm.home))
    return data.oMf[robot.frame_id(robot.ee_frame)].actInv(data.oMf[robot.frame_id(robot.tool_frame)])


def _finger_axis(model: mujoco.MjModel, robot: RobotModel) -> np.ndarray:
    """The first finger's travel (unit vector, flange frame), from the compiled twin at rest."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    joint = model.joint(robot.arm.gripper.joints[0]).id
    body = model.jnt_bodyid[joint]
    flange = model.body(robot.arm.ee_frame).id
    world_axis = data.xmat[body].reshape(3, 3) @ model.jnt_axis[joint]
    return data.xmat[flange].reshape(3, 3).T @ world_axis


class CameraRig:
    """Renders ``robot`` (default the A-2085-06) in its scene (``obstacles`` and ``objects`` on the default
    table) at given joint positions, from each of :data:`CAMERAS`: the scene camera frames the arm at
    home and the objects (:func:`framing_camera`), the wrist camera rides on the flange. Only the
    kinematics are computed (``mj_kinematics``): a picture shows exactly the configuration it is given —
    the joints, and the objects' poses and the fingers' opening when given — not a simulated step. Images are
    ``height × width × 3`` uint8."""

    def __init__(
        self,
        obstacles: Sequence[Obstacle] = (),
        width: int = 320,
        height: int = 240,
        robot: RobotModel | None = None,
        objects: Sequence[SceneObject] = (),
    ) -> None:
        if width <= 0 or height <= 0 or width % 2 or height % 2:
            raise ValueError(f"image size must be positive and even (video), got {width}×{height}")
        robot = robot if robot is not None else load_robot()
        spec = scene_spec(tuple(obstacles), robot=robot, objects=tuple(objects))
        add_wrist_camera(spec, robot)
        self.model = m = spec.compile()
        m.vis.global_.offwidth = max(width, m.vis.global_.offwidth)
        m.vis.global_.offheight = max(height, m.vis.global_.offheight)
        self.data = mujoco.MjData(m)
        self.width, self.height = width, height
        arm = robot.arm
        self._qpos = np.array([m.joint(name).qposadr[0] for name in arm.joint_names])
        fingers = arm.gripper.joints if arm.gripper is not None else ()
        self._fingers = np.array([m.joint(name).qposadr[0] for name in fingers], dtype=int)
        self._objects = np.array([m.joint(f"object/{o.name}").qposadr[0] for o in objects], dtype=int)
        self._renderer = offscreen_renderer(m, height, width)
        self.place(np.array(arm.home), gripper=arm.gripper.open_m if arm.gripper is not None else None)
        object_bodies = {m.body(f"object/{o.name}").id for o in objects}
        arm_bodies = [b for b in range(1, m.nbody) if b not in object_bodies]
        framed = framing_camera(m, self.data, arm_bodies + sorted(object_bodies))
        self._cameras = {"scene": framed, "wrist": "wrist"}
        self.names = CAMERAS

    def place(
        self,
        q: np.ndarray,
        objects: tuple[np.ndarray, np.ndarray] | None = None,
        gripper: float | None = None,
    ) -> None:
        """Put the arm at ``q``, the objects at ``objects`` (positions k × 3 and rotations k × 9, base
        frame) and every finger at ``gripper`` (m) when given."""
        qpos = self.data.qpos
        qpos[self._qpos] = q
        if gripper is not None and np.isfinite(gripper):
            qpos[self._fingers] = gripper
        if objects is not None:
            positions, rotations = objects
            for adr, position, rotation in zip(self._objects, positions, rotations, strict=True):
                qpos[adr : adr + 3] = position
                mujoco.mju_mat2Quat(qpos[adr + 3 : adr + 7], np.ascontiguousarray(rotation, dtype=float))
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def render(self, camera: str) -> np.ndarray:
        """The picture from ``camera`` of the configuration last placed (the renderer's buffer).
        Shadows and reflections are off: with Mesa's software renderer they cost 15× the picture."""
        self._renderer.update_scene(self.data, self._cameras[camera])
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()
