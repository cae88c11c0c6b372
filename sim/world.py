"""The MuJoCo slave world: a torque-controlled arm on a table, with obstacles and objects, as a Backend.

The arm is ``robots.mujoco_model.arm_spec`` of the robot given (the A-2085-06 by default: torque
actuators at ± the joints' effort limits, the drive's damping and armature, the tool force/torque
sensor, the gripper's servo if it has one). The scene adds a floor, a table whose top carries the
arm's base at the base-frame origin (base frame = world frame), one geom per
:class:`robots.obstacles.Obstacle` (keep-out obstacles translucent, contact obstacles solid, all with
the environment collision bits so that they touch the arm but not each other) and one free body per
:class:`sim.objects.SceneObject`, which touches the table, the obstacles, the arm and the other objects
— except a gripper arm's tool sphere (the point the controller steers sits between the fingers, where
a grasped object is).

Contact model. Environment geoms take precedence (``priority``) so their parameters decide every
arm–environment contact: ``solref = (5 ms, 1)`` — a 5 ms time constant, critically damped, the stiffest
MuJoCo keeps stable at a 1 ms step (it wants ≥ 2 steps) — and ``solimp = (0.95, 0.99, 1 mm)``, i.e.
95–99 % of that stiffness reached within 1 mm of penetration. Measured: the tool pushing a wall
with 12 N sinks 0.011 mm into it (the wall case of tests/test_reflection.py).

Grasping. MuJoCo's contacts are soft, its friction too: with the default pyramidal cone and friction as
soft as the normal (``impratio`` 1) a cube pinched by two fingers creeps down between them at a few
mm/s under its own weight. A scene with objects therefore takes an elliptic cone and friction ten times
stiffer than the normal (``GRASP_IMPRATIO``), MuJoCo's own advice for grasping; a scene without objects
keeps the defaults its contact measurements were made with.

Timing. One :meth:`step` is one control period ``dt`` (1 ms by default) made of ``substeps`` physics
steps; the torque written before it is held over all of them. What :meth:`read` returns: q and q̇
after the step; ``tau`` (the actuator torque that acted) and ``wrench`` from the last physics step,
which MuJoCo evaluates at that step's initial state — the ≤ 1 ms skew a real sensor has as well.

Wrench convention. MuJoCo's force/torque sensors give the force and torque that the parent body
(the flange) exerts on the child (the tool body, ``tool_tip``), in the tool site's axes, the torque
about the site. The tool body is massless, so flange force + environment force = 0: the environment's
wrench on the tool is the *negated* sensor reading, rotated to the base frame, about the tool point —
the definition of :attr:`robots.interfaces.ArmState.wrench`. A reading whose force or torque exceeds
``wrench_limit`` (10× the arm's largest static force/torque by default, see
:func:`max_static_wrench`) or is not finite cannot be physical: it is flagged (counted) and replaced
by NaN, the "no sensor reading" value, so it is never passed on.

Bad commands. A non-finite ``ArmCommand.tau`` is rejected and counted. Zero torque is not safe for an
arm under gravity (it falls), and the last good torque is not either (its feedback terms were
computed for a state that is gone, so held long enough they drive the arm away). The world applies
instead MuJoCo's own bias force at the current state, g(q) + C(q, q̇) q̇: the arm floats, and the
joints' physical damping brings it to rest where it is, the equivalent of HEBI's grav-comp hold.
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from robots.errors import ConfigurationError
from robots.interfaces import ArmCommand, ArmState
from robots.model import RobotModel, load_robot
from robots.mujoco_model import (
    BASE_CONTYPE,
    ENV_CONAFFINITY,
    ENV_CONTYPE,
    FORCE_SENSOR,
    GRIPPER_ACTUATOR,
    TABLE_CONAFFINITY,
    TOOL_CONTYPE,
    TOOL_SITE,
    TORQUE_SENSOR,
    arm_spec,
)
from robots.numerics import mat3
from robots.obstacles import Obstacle
from robots.payload import Payload
from sim.effort_sensor import SeriesElasticSensor
from sim.kit import KitSpec
from sim.objects import SceneObject

CONTACT_SOLREF = (0.005, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
CONTACT_FRICTION = (0.8, 0.005, 0.0001)
KEEP_OUT_RGBA = (0.2, 0.5, 0.9, 0.3)
CONTACT_RGBA = (0.35, 0.65, 0.35, 1.0)
TABLE_RGBA = (0.55, 0.42, 0.3, 1.0)
FLOOR_RGBA = (0.8, 0.8, 0.8, 1.0)
#: Ratio of the plausibility bound to the arm's largest static wrench.
WRENCH_PLAUSIBILITY_FACTOR = 10.0
#: The shortest lever (m) between an arm's strong joints and its tool in a working pose, for the bound
#: below: one A-2085-06 link; the other arms' are longer, so their bound is looser, never tighter.
SHORTEST_LEVER_M = 0.325
#: Collision bits of objects (they meet the table, obstacles, the arm and each other) and of a gripper
#: arm's tool sphere (it meets the table and obstacles, not objects).
OBJECT_CONTYPE, OBJECT_CONAFFINITY = 1 | 8, 1 | 2 | BASE_CONTYPE
TOOL_CONAFFINITY = 0
OBJECT_RGBA = (0.9, 0.75, 0.1, 1.0)
#: Friction's stiffness over the normal's in a scene with objects (MuJoCo's ``impratio``; module docstring).
GRASP_IMPRATIO = 10.0


def max_static_wrench(effort: np.ndarray, lever: float = SHORTEST_LEVER_M) -> tuple[float, float]:
    """The largest static force (N) and torque (N·m) the arm can hold at the tool, as a bound:

        F_max = max_i τ_max,i / lever,   M_max = max_i τ_max,i

    ``lever`` is the shortest lever between the strong joints and the tool in a working pose (one
    link, 0.325 m): 38 N·m / 0.325 m ≈ 117 N for the A-2085-06. Near a singularity the structure can
    bear more, which is why readings are only rejected beyond a multiple of these numbers.
    """
    strongest = float(np.max(effort))
    return strongest / lever, strongest


#: How deep (m) the start configuration may put any link into an obstacle or the table: a tool resting on
#: a surface touches it, one that starts inside would be flung out by the contact.
MAX_START_PENETRATION = 1e-3


class StartInsideObstacleError(ConfigurationError):
    """The arm's start configuration lies inside an obstacle (the message names it and the depth)."""


@dataclass
class Table:
    """A box table; its top is the plane z = 0 of the base frame, and the floor lies ``height`` below."""

    size_x: float = 1.2
    size_y: float = 1.0
    height: float = 0.75
    center_x: float = 0.3  # the arm stands 0.3 m from the back edge, its workspace over the table
    center_y: float = 0.0


@dataclass
class WorldCounters:
    """Rejected commands (non-finite torque), clipped commands (beyond the actuator range) and
    rejected wrench readings (non-finite or beyond the plausibility bound)."""

    rejected_commands: int = 0
    clipped_commands: int = 0
    rejected_wrench: int = 0


_SHAPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
}


def _mujoco_size(obstacle: Obstacle) -> list[float]:
    """Obstacle sizes (full extents / radius, length) → MuJoCo's (half extents / radius, half length)."""
    s = obstacle.size
    if obstacle.shape == "box":
        return list(s / 2)
    if obstacle.shape == "sphere":
        return [s[0], 0.0, 0.0]
    return [s[0], s[1] / 2, 0.0]


def _env_geom(body: mujoco.MjsBody, name: str, rgba: tuple[float, ...]) -> mujoco.MjsGeom:
    geom = body.add_geom(name=name)
    geom.contype, geom.conaffinity = ENV_CONTYPE, ENV_CONAFFINITY
    geom.priority = 1
    geom.solref = CONTACT_SOLREF
    geom.solimp = CONTACT_SOLIMP
    geom.friction = CONTACT_FRICTION
    geom.rgba = rgba
    return geom


def scene_spec(
    obstacles: Sequence[Obstacle] = (),
    timestep: float = 0.001,
    table: Table | None = None,
    payload: Payload | None = None,
    robot: RobotModel | None = None,
    objects: Sequence[SceneObject] = (),
) -> mujoco.MjSpec:
    """``robot`` (default the A-2085-06) on its table with a floor, a light, ``obstacles`` (geoms named
    ``obstacle/<name>``) and ``objects`` (free bodies named ``object/<name>``), its tool carrying
    ``payload`` (a body ``payload`` with the payload's mass and inertia, no geometry)."""
    table = table if table is not None else Table()
    robot = robot if robot is not None else load_robot()
    spec = arm_spec(robot, timestep)
    if objects:  # a pinched object must not creep out of the fingers (module docstring, "Grasping")
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = GRASP_IMPRATIO
    tool = spec.body(robot.arm.tool_frame)
    if robot.arm.gripper is not None:
        for geom in tool.geoms:
            geom.contype, geom.conaffinity = TOOL_CONTYPE, TOOL_CONAFFINITY
    if payload is not None and payload.mass > 0.0:
        body = tool.add_body(name="payload")
        body.ipos = list(payload.com)
        body.mass = payload.mass
        body.inertia = [0.4 * payload.mass * payload.radius**2] * 3
    world = spec.worldbody
    world.add_light(pos=[0.5, -0.5, 2.0], dir=[-0.2, 0.2, -1.0], diffuse=[0.8, 0.8, 0.8])
    world.add_light(pos=[-0.5, 0.5, 2.0], dir=[0.2, -0.2, -1.0], diffuse=[0.4, 0.4, 0.4])
    floor = _env_geom(world, "floor", FLOOR_RGBA)
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [3.0, 3.0, 0.05]
    floor.pos = [0.0, 0.0, -table.height]
    top = _env_geom(world, "table", TABLE_RGBA)
    top.type = mujoco.mjtGeom.mjGEOM_BOX
    top.size = [table.size_x / 2, table.size_y / 2, table.height / 2]
    top.pos = [table.center_x, table.center_y, -table.height / 2]
    top.conaffinity = TABLE_CONAFFINITY
    names = set()
    for obstacle in obstacles:
        if obstacle.name in names:
            raise ValueError(f"obstacle names must be unique, {obstacle.name!r} repeats")
        names.add(obstacle.name)
        geom = _env_geom(
            world, f"obstacle/{obstacle.name}", CONTACT_RGBA if obstacle.contact else KEEP_OUT_RGBA
        )
        geom.type = _SHAPES[obstacle.shape]
        geom.size = _mujoco_size(obstacle)
        geom.pos = obstacle.pos
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(obstacle.rotation).reshape(-1))
        geom.quat = quat
    for item in objects:
        add_object(spec, item)
    return spec


def add_object(spec: mujoco.MjSpec, item: SceneObject) -> None:
    """``item`` as a free body ``object/<name>`` (:mod:`sim.objects`) with its mass and inertia (the scene's
    compiler takes no inertia from geoms), its friction the sliding coefficient."""
    body = spec.worldbody.add_body(name=f"object/{item.name}", pos=list(item.pos))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(item.rotation).reshape(-1))
    body.quat = quat
    body.explicitinertial = True
    body.ipos = [0.0, 0.0, 0.0]
    body.mass = item.mass_kg
    body.inertia = list(item.inertia)
    body.add_freejoint(name=f"object/{item.name}")
    geom = body.add_geom(name=f"object/{item.name}")
    geom.type = _SHAPES[item.shape]
    geom.size = item.mujoco_size
    geom.friction = [item.friction, 0.005, 0.0001]
    geom.contype, geom.conaffinity = OBJECT_CONTYPE, OBJECT_CONAFFINITY
    geom.condim = 4  # torsional friction: a pinched object does not spin about the fingers' axis
    geom.solref = CONTACT_SOLREF
    geom.solimp = CONTACT_SOLIMP
    geom.rgba = OBJECT_RGBA


class MujocoWorld:
    """The simulated slave (a :class:`robots.interfaces.Backend`); see the module docstring.

    ``control_dt`` is the control period, ``substeps`` the physics steps per period (physics timestep
    = control_dt / substeps). ``kit`` is the hardware (:class:`sim.kit.KitSpec`; None: the real kit,
    without a wrist sensor). ``wrench_noise`` adds zero-mean Gaussian noise (std, N and N·m) to a wrist
    sensor's reading, off by default. ``viewer`` opens MuJoCo's passive viewer when a display exists
    (``DISPLAY`` set), otherwise it is ignored. ``robot`` is the arm (default the A-2085-06) and
    ``objects`` the free bodies on the table; their poses are :attr:`object_pos` / :attr:`object_rot`
    after every step (k × 3 and k × 9, base frame). An arm with a gripper takes
    :attr:`robots.interfaces.ArmCommand.gripper` and reports its opening in ``ArmState.gripper``.
    """

    def __init__(
        self,
        obstacles: Sequence[Obstacle] = (),
        control_dt: float = 0.001,
        substeps: int = 1,
        table: Table | None = None,
        kit: KitSpec | None = None,
        wrench_noise: float = 0.0,
        wrench_limit: tuple[float, float] | None = None,
        seed: int = 0,
        viewer: bool = False,
        robot: RobotModel | None = None,
        objects: Sequence[SceneObject] = (),
    ) -> None:
        if not (math.isfinite(control_dt) and control_dt > 0):
            raise ValueError(f"control_dt must be a positive number of seconds, got {control_dt}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps must be an integer ≥ 1, got {substeps!r}")
        if not (math.isfinite(wrench_noise) and wrench_noise >= 0):
            raise ValueError(f"wrench_noise must be finite and ≥ 0, got {wrench_noise}")
        self.kit = kit = kit if kit is not None else KitSpec()
        self.robot = robot = robot if robot is not None else load_robot()
        arm = robot.arm
        self.obstacles = tuple(obstacles)
        self.objects = tuple(objects)
        self.model = scene_spec(
            self.obstacles, control_dt / substeps, table, kit.payload, robot, self.objects
        ).compile()
        self.data = mujoco.MjData(self.model)
        self._dt = float(control_dt)
        self.substeps = substeps
        m = self.model
        n = arm.dof
        self.n = n
        self.counters = WorldCounters()
        self.state = ArmState(
            q=np.zeros(n),
            dq=np.zeros(n),
            tau=np.zeros(n),
            wrench=np.full(6, np.nan),
            gripper=np.full(1, np.nan),
        )
        actuators = [m.actuator(name).id for name in arm.joint_names]
        self._ctrl_low = m.actuator_ctrlrange[actuators, 0].copy()
        self._ctrl_high = m.actuator_ctrlrange[actuators, 1].copy()
        self._qadr = np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in actuators])
        self._dofadr = np.array([m.jnt_dofadr[m.actuator_trnid[i, 0]] for i in actuators])
        self.gripper = arm.gripper
        self._gripper_actuator = m.actuator(GRIPPER_ACTUATOR).id if arm.gripper is not None else -1
        self._gripper_qadr = (
            int(m.jnt_qposadr[m.joint(arm.gripper.joints[0]).id]) if arm.gripper is not None else -1
        )
        self._object_bodies = np.array([m.body(f"object/{o.name}").id for o in self.objects], dtype=int)
        self.object_pos = np.zeros((len(self.objects), 3))
        self.object_rot = np.zeros((len(self.objects), 9))
        self._tool_site = m.site(TOOL_SITE).id
        self._tool_body = m.site_bodyid[self._tool_site]
        self._force_adr = m.sensor_adr[m.sensor(FORCE_SENSOR).id]
        self._torque_adr = m.sensor_adr[m.sensor(TORQUE_SENSOR).id]
        if wrench_limit is None:
            force, torque = max_static_wrench(self._ctrl_high)
            wrench_limit = (WRENCH_PLAUSIBILITY_FACTOR * force, WRENCH_PLAUSIBILITY_FACTOR * torque)
        self.wrench_limit = (float(wrench_limit[0]), float(wrench_limit[1]))
        self.wrench_noise = float(wrench_noise)
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros(6)
        self.effort_sensor = (
            SeriesElasticSensor(arm.springs, kit.effort_noise, seed=kit.seed) if kit.effort_sensing else None
        )
        # The command of each of the last delay + 1 periods, by period: the one written in period k acts
        # in period k + delay, and a period without a write repeats the one before (column n: the
        # gripper's set-point, where there is one).
        self._delay = kit.delay_cycles(self._dt, arm.actuation_delay_s)
        self._queue = np.zeros((self._delay + 1, n + 1))
        self._gripper_open = arm.gripper.open_m if arm.gripper is not None else 0.0
        self._steps = 0  # periods stepped since reset
        self._armature = m.dof_armature[self._dofadr].copy()
        self._link_torque = np.zeros(n)
        arm_bodies = set(range(1, m.nbody)) - set(self._object_bodies.tolist())
        self.arm_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in arm_bodies])
        self._arm_geom_set = {int(g) for g in self.arm_geoms}
        self.tool_geoms = np.array([g for g in self.arm_geoms if m.geom_bodyid[g] == self._tool_body])
        self.obstacle_geoms = np.array([m.geom(f"obstacle/{o.name}").id for o in self.obstacles], dtype=int)
        self._distances = np.zeros(len(self.obstacles))
        tool = {int(g) for g in self.tool_geoms}
        #: Per obstacle, the arm geoms its clearance is measured from (the tool may touch contact obstacles).
        self._clearance_geoms = [
            [int(g) for g in self.arm_geoms if not (o.contact and int(g) in tool)] for o in self.obstacles
        ]
        self._fromto = np.zeros(6)
        self._contact6 = np.zeros(6)
        self._contact_wrench = np.zeros(6)
        self._ctrl_low_values = self._ctrl_low.tolist()
        self._ctrl_high_values = self._ctrl_high.tolist()
        # Views into MuJoCo's data (its buffers never move), so a cycle reads them without indexing.
        d = self.data
        self._qpos = _consecutive_view(d.qpos, self._qadr)
        self._qvel = _consecutive_view(d.qvel, self._dofadr)
        self._ctrl = d.ctrl[:n]
        self._actuator_force = d.actuator_force[:n]
        self._qfrc_passive = _consecutive_view(d.qfrc_passive, self._dofadr)
        self._qacc = _consecutive_view(d.qacc, self._dofadr)
        self._tool_xmat = d.site_xmat[self._tool_site]
        self._force_sensor = d.sensordata[self._force_adr : self._force_adr + 3]
        self._torque_sensor = d.sensordata[self._torque_adr : self._torque_adr + 3]
        self._viewer = None
        if viewer and os.environ.get("DISPLAY"):
            from mujoco import viewer as mujoco_viewer  # needs a display; imported only then

            self._viewer = mujoco_viewer.launch_passive(m, self.data)
        self.reset(np.zeros(n))

    # ------------------------------------------------------------------ Backend
    @property
    def dt(self) -> float:
        """Control period (s)."""
        return self._dt

    def reset(self, q0: np.ndarray, dq0: np.ndarray | None = None) -> ArmState:
        """Put the arm at rest (or at ``dq0``) in ``q0`` at time 0; returns the state. Until the first
        command written lands (after the actuation delay) the arm is held against gravity there, as the
        modules' gravity compensation holds it before a controller takes over."""
        q0 = self._vector("q0", q0)
        dq0 = np.zeros(self.n) if dq0 is None else self._vector("dq0", dq0)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q0
        self.data.qvel[self._dofadr] = dq0
        if self.gripper is not None:  # every finger open (the others follow the first)
            for name in self.gripper.joints:
                self.data.qpos[self.model.jnt_qposadr[self.model.joint(name).id]] = self._gripper_open
        mujoco.mj_forward(self.model, self.data)
        self._queue[:, : self.n] = self.data.qfrc_bias[self._dofadr]
        self._queue[:, self.n] = self._gripper_open
        self._steps = 0
        self._apply(self._queue[0])  # the state read at reset is the held one
        mujoco.mj_forward(self.model, self.data)
        self._update_objects()
        if self.effort_sensor is not None:
            self.effort_sensor.reset(self._transmitted_torque())
        return self.read()

    def place(self, q: np.ndarray) -> None:
        """Put the arm's joints at ``q`` and update the geometry (``mj_kinematics``) without stepping the
        physics: for measuring recorded configurations after a run (velocities and time untouched)."""
        self.data.qpos[self._qadr] = self._vector("q", q)
        mujoco.mj_kinematics(self.model, self.data)

    def read(self) -> ArmState:
        """Refill and return :attr:`state` (see the module docstring for timing and conventions)."""
        d, s = self.data, self.state
        s.t = d.time
        s.q[:] = self._qpos if self._qpos is not None else d.qpos[self._qadr]
        s.dq[:] = self._qvel if self._qvel is not None else d.qvel[self._dofadr]
        torque = self._transmitted_torque()
        s.tau[:] = torque if self.effort_sensor is None else self.effort_sensor.read(torque)
        if self.gripper is not None:
            s.gripper[0] = d.qpos[self._gripper_qadr]
        wrench = s.wrench
        if not self.kit.wrist_sensor:
            return s
        wrench[:] = self._sensor_wrench()
        if self.wrench_noise > 0:
            self._rng.standard_normal(out=self._noise)
            wrench += self.wrench_noise * self._noise
        fx, fy, fz, mx, my, mz = wrench.tolist()
        fmax, mmax = self.wrench_limit
        if not (fx * fx + fy * fy + fz * fz <= fmax * fmax and mx * mx + my * my + mz * mz <= mmax * mmax):
            self.counters.rejected_wrench += 1
            wrench.fill(np.nan)
        return s

    def write(self, command: ArmCommand) -> None:
        """Apply ``command.tau`` (clipped to the actuator range) for one period, once the actuation delay
        has passed (:attr:`kit`); a non-finite torque is rejected, counted, and replaced by the
        bias-force hold (module docstring). The gripper's command (0 open, 1 closed) becomes its servo's
        set-point after the same delay; a non-finite one keeps the last."""
        tau = command.tau
        if getattr(tau, "shape", None) != (self.n,):
            raise ValueError(
                f"ArmCommand.tau must have shape ({self.n},), got {getattr(tau, 'shape', tau)!r}"
            )
        row = self._queue[self._steps % len(self._queue)]
        if self.gripper is not None and math.isfinite(command.gripper[0]):
            row[self.n] = self.gripper.opening(float(command.gripper[0]))
        ctrl = row[: self.n]
        values = tau.tolist()
        if not math.isfinite(sum(values)):
            self.counters.rejected_commands += 1
            ctrl[:] = self.data.qfrc_bias[self._dofadr]
            values = ctrl.tolist()
        else:
            ctrl[:] = tau
        low, high = self._ctrl_low_values, self._ctrl_high_values
        if any(map(operator.lt, values, low)) or any(map(operator.gt, values, high)):
            self.counters.clipped_commands += 1
            np.clip(ctrl, self._ctrl_low, self._ctrl_high, out=ctrl)

    def step(self) -> None:
        """Advance one control period (``substeps`` physics steps) under the torque written the actuation
        delay ago (this period's without a delay)."""
        m, d = self.model, self.data
        queue, k = self._queue, self._steps
        self._apply(queue[(k - self._delay) % len(queue)])
        for _ in range(self.substeps):
            mujoco.mj_step(m, d)
        queue[(k + 1) % len(queue)] = queue[k % len(queue)]
        self._steps = k + 1
        self._update_objects()
        if self._viewer is not None and self._viewer.is_running():
            self._viewer.sync()

    def _apply(self, row: np.ndarray) -> None:
        """Set MuJoCo's controls from a queued row: the arm's torques and the gripper's set-point."""
        self._ctrl[:] = row[: self.n]
        if self._gripper_actuator >= 0:
            self.data.ctrl[self._gripper_actuator] = row[self.n]

    def _update_objects(self) -> None:
        """Refill :attr:`object_pos` and :attr:`object_rot` from the bodies' poses."""
        if len(self._object_bodies):
            self.object_pos[:] = self.data.xpos[self._object_bodies]
            self.object_rot[:] = self.data.xmat[self._object_bodies]

    def close(self) -> None:
        """Stop commanding (zero torque) and close the viewer if one is open."""
        self.data.ctrl[:] = 0.0
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    # ------------------------------------------------------------------ ground truth for metrics
    def _vector(self, name: str, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,) or not np.all(np.isfinite(x)):
            raise ValueError(f"{name} must be {self.n} finite numbers, got {x!r}")
        return x

    def _transmitted_torque(self) -> np.ndarray:
        """τ_s = τ_actuator + qfrc_passive − I_a q̈ (:mod:`sim.effort_sensor`): what the joints' springs pass
        on to the links, at the last physics step (a buffer refilled on every call)."""
        d, out = self.data, self._link_torque
        out[:] = self._actuator_force
        out += self._qfrc_passive if self._qfrc_passive is not None else d.qfrc_passive[self._dofadr]
        out -= self._armature * (self._qacc if self._qacc is not None else d.qacc[self._dofadr])
        return out

    def _sensor_wrench(self) -> tuple[float, ...]:
        """Environment wrench on the tool from the wrist sensor: [f; m] = −R_site · [f_s; m_s]."""
        r = self._tool_xmat.tolist()
        fx, fy, fz = mat3.matvec(r, self._force_sensor.tolist())
        mx, my, mz = mat3.matvec(r, self._torque_sensor.tolist())
        return (-fx, -fy, -fz, -mx, -my, -mz)

    @property
    def tool_position(self) -> np.ndarray:
        """The tool point (base frame, m), where the wrench is expressed (a view into MuJoCo's data)."""
        return self.data.site_xpos[self._tool_site]

    def contact_wrench(self) -> np.ndarray:
        """The true wrench [f; m] of all contacts on the tool, base frame, about the tool point, from
        ``mj_contactForce`` (a buffer refilled on every call). Contact forces act along the contact
        frame's rows (f = Fᵀ·f_c, m = Fᵀ·m_c + (p_c − p_tool) × f); MuJoCo's force is the one geom1
        exerts on geom2, so it is negated when the tool is geom1."""
        m, d = self.model, self.data
        out = self._contact_wrench
        out.fill(0.0)
        if d.ncon == 0:
            return out
        geom_body, tool = m.geom_bodyid, self._tool_body
        tx, ty, tz = self.tool_position.tolist()
        for i in range(d.ncon):
            contact = d.contact[i]
            b1, b2 = geom_body[contact.geom1], geom_body[contact.geom2]
            if tool not in (b1, b2):
                continue
            mujoco.mj_contactForce(m, d, i, self._contact6)
            frame = mat3.transpose(contact.frame.tolist())
            c = self._contact6.tolist()
            fx, fy, fz = mat3.matvec(frame, c[:3])
            mx, my, mz = mat3.matvec(frame, c[3:])
            if b1 == tool:
                fx, fy, fz, mx, my, mz = -fx, -fy, -fz, -mx, -my, -mz
            px, py, pz = contact.pos.tolist()
            rx, ry, rz = px - tx, py - ty, pz - tz
            out += (fx, fy, fz, mx + ry * fz - rz * fy, my + rz * fx - rx * fz, mz + rx * fy - ry * fx)
        return out

    def contact_force(self) -> np.ndarray:
        """The true total contact force on the tool (N, base frame): the first half of
        :meth:`contact_wrench`."""
        return self.contact_wrench()[:3]

    def arm_contacts(self) -> int:
        """Number of active contacts between any arm geom except the tool and the environment (objects
        included: a finger holding one touches it)."""
        m, d = self.model, self.data
        tool, arm = self._tool_body, self._arm_geom_set
        count = 0
        for i in range(d.ncon):
            c = d.contact[i]
            if tool not in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]) and (
                c.geom1 in arm or c.geom2 in arm
            ):
                count += 1
        return count

    def check_start(
        self,
        max_penetration: float = MAX_START_PENETRATION,
        subject: str = "the start configuration (robot.q0)",
        remedy: str = "move robot.q0 or the obstacle",
        table: bool = True,
    ) -> None:
        """Raise :class:`StartInsideObstacleError` if, at the current configuration, any moving link — the
        tool included — is more than ``max_penetration`` (m) inside an obstacle or (``table``) the
        table. The message names ``subject``, the surface and the depth, and ends with ``remedy``."""
        m, d = self.model, self.data
        moving = [int(g) for g in self.arm_geoms if m.body_weldid[m.geom_bodyid[g]] != 0]
        # the links turned by the first joint alone stand on the table (robots.mujoco_model)
        above = [g for g in moving if m.geom_contype[g] != BASE_CONTYPE]
        surfaces = [
            (f"obstacle {o.name!r}", int(g), moving)
            for o, g in zip(self.obstacles, self.obstacle_geoms, strict=True)
        ]
        if table:
            surfaces.append(("the table", m.geom("table").id, above))
        for label, surface, geoms in surfaces:
            depth = -min(mujoco.mj_geomDistance(m, d, g, surface, 1.0, self._fromto) for g in geoms)
            if depth > max_penetration:
                raise StartInsideObstacleError(
                    f"{subject} puts the arm {1e3 * depth:.1f} mm inside {label}; "
                    f"at most {1e3 * max_penetration:.0f} mm is allowed: {remedy}"
                )

    def distances(self, distmax: float = 1.0) -> np.ndarray:
        """Per obstacle, :meth:`distance` (a buffer refilled on every call)."""
        for k in range(len(self.obstacles)):
            self._distances[k] = self.distance(k, distmax)
        return self._distances

    def distance(self, k: int, distmax: float = 1.0) -> float:
        """The closest approach (m, signed: < 0 is penetration) of the arm's geoms to obstacle ``k``,
        from ``mj_geomDistance`` (capped at ``distmax``). For contact obstacles the tool is left out —
        it may touch them. Positions are those of the last physics step."""
        m, d = self.model, self.data
        geom = int(self.obstacle_geoms[k])
        closest = distmax
        for arm_geom in self._clearance_geoms[k]:
            closest = min(closest, mujoco.mj_geomDistance(m, d, arm_geom, geom, distmax, self._fromto))
        return closest


def _consecutive_view(array: np.ndarray, addresses: np.ndarray) -> np.ndarray | None:
    """``array[addresses]`` as a view when the addresses are consecutive, else None (index then)."""
    start = int(addresses[0]) if len(addresses) else 0
    if np.array_equal(addresses, np.arange(start, start + len(addresses))):
        return array[start : start + len(addresses)]
    return None
