"""Self- and environment-collision avoidance as linear inequality rows ``G v ≤ h`` (velocity dampers).

For a pair of convex geoms (a, b), coal (through Pinocchio's geometry model) gives the signed
distance d, the witness points p_a, p_b and the unit normal n pointing from a to b. The distance
rate is ḋ = nᵀ (ṗ_b − ṗ_a), where ṗ is the velocity of the body point at the witness point:
J_p = J_lin − [p]× J_ang with the joint Jacobian in WORLD convention (the velocity of the body point
at the world origin, translated to p), restricted to the joints that move the body.
The velocity damper of Faverjon & Tournassoud keeps d ≥ d_s:

    ḋ ≥ −ξ (d − d_s) / (d_i − d_s)    for d < d_i,    i.e.   nᵀ (J_a − J_b) v ≤ ξ (d − d_s)/(d_i − d_s)

Defaults: safety distance d_s = 10 mm (the guaranteed clearance), influence distance d_i = 50 mm
(rows are added inside it), approach speed ξ = 0.5 m/s (the largest approach speed allowed at d_i;
the gap then closes at most at the rate ξ/(d_i − d_s) = 12.5 /s, time constant 80 ms).
Below d_s the same row asks the pair to separate.

Pairs are built once: self pairs between geoms at least ``min_joint_gap`` joints apart in the chain
(2 by default: wrist, tool and elbow geoms against base, shoulder and first tube, and the folded
wrist against itself — adjacent bodies always touch at their joint), and obstacle pairs.
Obstacles become geometry objects on the universe joint; a keep-out obstacle is paired with every
robot geom, a contact obstacle with every geom except those on the tool frame (the tool tip may
touch it). Culling by a motion bound: each pair keeps a lower bound on its distance — its last
exact distance, lowered every cycle by the most the joint step since could have closed it
(Σ_j R_j |Δq_j| over the joints moving either geom, R_j the reach from joint j's axis) — and only
pairs whose bound has fallen under d_i call coal.

The look-ahead check. One witness point per pair linearises d well only where the closest points are
unique. When two faces (or a face and an edge) are nearly parallel, the witness point is one point of
a whole patch: a rotation about an axis through it leaves its rate at zero while a corner of the
patch dives in, ρ |ω| dt per step (a 14 cm wrist housing turning at 9 rad/s: 0.5 mm in 1 ms). So
every solved step is checked against the exact geometry before it is returned: the distances of
the rows' pairs at q⁺ = q ⊕ v dt (coal again, forward kinematics only). A pair that would end under
min(d_s, d) gets a second row, the damper linearised at q⁺ with the witness points there,

    d(q⁺) + ∇d(q⁺)·(v' − v) dt ≥ d − ξ dt (d − d_s)/(d_i − d_s)   (the damper's own promise for the step),

and the QP is solved again with it (at most ``LOOKAHEAD_ROUNDS`` times, ``LOOKAHEAD_ROWS`` extra rows
in all); a step still short after that is refused (v = 0). The checked clearance is then d_s to
``LOOKAHEAD_TOLERANCE`` for the pairs with rows (the ``max_rows`` closest inside d_i).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import coal
import numpy as np
import pinocchio as pin

from robots.configuration import Configuration
from robots.model import RobotModel
from robots.obstacles import Obstacle
from tasks.task import check_non_negative

DEFAULT_SAFETY_DISTANCE = 0.010  # m
DEFAULT_INFLUENCE_DISTANCE = 0.050  # m
DEFAULT_APPROACH_SPEED = 0.5  # m/s
#: A damper row whose distance rate per unit joint velocity is below this (m/rad) cannot be moved.
MIN_ROW_NORM = 1e-9

#: coal's GJK tolerance (its default is 1e-6): witness points on curved geoms (the tubes) are then
#: exact enough that the rows match the measured distance rate to ~1e-6 m/s.
GJK_TOLERANCE = 1e-9

#: The look-ahead check (module docstring): rounds of extra rows a step may get, the extra rows
#: reserved for them, and how far under min(d_s, d) a checked step may end (the second-order slack).
LOOKAHEAD_ROUNDS = 3
LOOKAHEAD_ROWS = 4
LOOKAHEAD_TOLERANCE = 1e-7  # m


def obstacle_shape(obstacle: Obstacle) -> coal.CollisionGeometry:
    """The coal primitive of an obstacle (box: full extents; cylinder/capsule: radius, length along z)."""
    size = obstacle.size
    if obstacle.shape == "box":
        return coal.Box(*size)
    if obstacle.shape == "sphere":
        return coal.Sphere(size[0])
    if obstacle.shape == "cylinder":
        return coal.Cylinder(size[0], size[1])
    return coal.Capsule(size[0], size[1])


def _wrench_lines(result: coal.DistanceResult, out: np.ndarray) -> None:
    """out[0], out[1] = [n; p_a × n], [n; p_b × n]: the witness points p_a, p_b and the normal n of a
    distance result as wrench lines, so that nᵀ J_p v = fᵀ J v with the WORLD joint Jacobian J."""
    nx, ny, nz = result.normal.tolist()
    ax, ay, az = result.getNearestPoint1().tolist()
    bx, by, bz = result.getNearestPoint2().tolist()
    out[0] = (nx, ny, nz, ay * nz - az * ny, az * nx - ax * nz, ax * ny - ay * nx)
    out[1] = (nx, ny, nz, by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx)


def _joint_gap(model: pin.Model, a: int, b: int) -> int:
    """Number of joints on the kinematic path between the bodies of joints a and b."""
    ancestors_a = list(model.supports[a])
    ancestors_b = list(model.supports[b])
    common = len([j for j in ancestors_a if j in ancestors_b])
    return (len(ancestors_a) - common) + (len(ancestors_b) - common)


def _joint_reach(model: pin.Model, geoms) -> np.ndarray:
    """R_j (per velocity index): an upper bound on the distance from joint j's axis to any point of a
    geom it carries — the chain of joint offsets from j to the geom's joint, plus the geom's
    placement offset and bounding radius (triangle inequality; the distance to the axis is at most
    the distance to the joint origin)."""
    reach = np.zeros(model.nv)
    for geom in geoms:
        geom.geometry.computeLocalAABB()
        radius = np.linalg.norm(geom.geometry.aabb_center) + geom.geometry.aabb_radius
        tail = np.linalg.norm(geom.placement.translation) + radius
        joint = geom.parentJoint
        while joint > 0:
            idx_v, n_v = model.joints[joint].idx_v, model.joints[joint].nv
            reach[idx_v : idx_v + n_v] = np.maximum(reach[idx_v : idx_v + n_v], tail)
            tail += np.linalg.norm(model.jointPlacements[joint].translation)
            joint = model.parents[joint]
    return reach


def srdf_link(model: pin.Model, frame: int, named: set[str]) -> str:
    """The link the SRDF speaks for at ``frame``: its own if the SRDF names it, else that of the nearest
    link it is fixed to that the SRDF names (a flange, a tool frame added to the description), stopping
    at a moving joint, the root, or a frame that is its own parent (a joint Pinocchio's reduced model
    locked, such as a gripper's finger, is left so)."""
    start = frame
    while model.frames[frame].name not in named:
        parent = model.frames[frame].parentFrame
        if model.frames[frame].type == pin.FrameType.JOINT or frame == 0 or parent == frame:
            return model.frames[start].name
        frame = parent
    return model.frames[frame].name


def self_collision_pairs(robot: RobotModel, min_joint_gap: int = 2) -> list[tuple[int, int]]:
    """Robot geom index pairs whose bodies are at least ``min_joint_gap`` joints apart, less the link
    pairs the arm's SRDF says never collide (:attr:`robots.arms.spec.ArmSpec.disabled_pairs`; a link it
    does not name speaks through the link it is fixed to, :func:`srdf_link`)."""
    geoms = robot.collision_model.geometryObjects
    disabled = robot.arm.disabled_pairs if robot.arm is not None else frozenset()
    named = {name for pair in disabled for name in pair}
    link = [srdf_link(robot.model, g.parentFrame, named) for g in geoms]
    return [
        (i, j)
        for i in range(len(geoms))
        for j in range(i + 1, len(geoms))
        if _joint_gap(robot.model, geoms[i].parentJoint, geoms[j].parentJoint) >= min_joint_gap
        and frozenset((link[i], link[j])) not in disabled
    ]


class CollisionAvoidance:
    """Velocity-damper rows for self-collision and obstacles (see the module docstring).

    ``max_rows`` bounds the rows per cycle: if more pairs are inside d_i, the closest are kept.
    """

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle] = (),
        self_collision: bool = True,
        safety_distance: float = DEFAULT_SAFETY_DISTANCE,
        influence_distance: float = DEFAULT_INFLUENCE_DISTANCE,
        approach_speed: float = DEFAULT_APPROACH_SPEED,
        min_joint_gap: int = 2,
        max_rows: int = 16,
    ) -> None:
        self.safety_distance = check_non_negative(safety_distance, "safety_distance")
        self.influence_distance = check_non_negative(influence_distance, "influence_distance")
        self.approach_speed = check_non_negative(approach_speed, "approach_speed")
        if self.influence_distance <= self.safety_distance:
            raise ValueError(
                f"influence_distance ({influence_distance}) must exceed safety_distance ({safety_distance})"
            )
        if self.approach_speed == 0.0:
            raise ValueError("approach_speed must be positive")
        if max_rows < 1:
            raise ValueError(f"max_rows must be at least 1, got {max_rows}")
        names = [o.name for o in obstacles]
        if len(set(names)) != len(names):
            raise ValueError(f"obstacle names must be unique, got {names}")
        self.robot = robot
        self.max_rows = max_rows
        self._rate = self.approach_speed / (self.influence_distance - self.safety_distance)

        model = robot.model
        self.geometry_model = robot.collision_model.copy()
        # The robot geoms' joints and frames, copied: adding an obstacle may reallocate the vector that
        # geometryObjects' elements refer into.
        robot_geoms = [(g.parentJoint, g.parentFrame) for g in self.geometry_model.geometryObjects]
        tool_frame = model.getFrameId(robot.tool_frame) if model.existFrame(robot.tool_frame) else -1
        pairs = self_collision_pairs(robot, min_joint_gap) if self_collision else []
        for obstacle in obstacles:
            placement = pin.SE3(np.array(obstacle.rotation), np.array(obstacle.pos))
            index = self.geometry_model.addGeometryObject(
                pin.GeometryObject(f"obstacle:{obstacle.name}", 0, 0, placement, obstacle_shape(obstacle))
            )
            for g, (joint, frame) in enumerate(robot_geoms):
                if joint == 0 or (obstacle.contact and frame == tool_frame):
                    continue  # a fixed base geom cannot move away; the tool tip may touch a contact obstacle
                if obstacle.mount and list(model.supports[joint]) == [0, 1]:
                    continue  # turned by the first joint alone, it stands on its mount (Obstacle.mount)
                pairs.append((g, index))
        if not pairs:
            raise ValueError("CollisionAvoidance: no collision pairs (no self-collision and no obstacles)")
        for a, b in pairs:
            self.geometry_model.addCollisionPair(pin.CollisionPair(a, b))
        self.geometry_data = pin.GeometryData(self.geometry_model)
        for request in self.geometry_data.distanceRequests:
            request.gjk_tolerance = GJK_TOLERANCE
        geoms = self.geometry_model.geometryObjects
        self.pairs: tuple[tuple[int, int], ...] = tuple(pairs)
        self.pair_names: tuple[str, ...] = tuple(f"{geoms[a].name}|{geoms[b].name}" for a, b in pairs)

        # Joint-support column masks (1 where the joint moves the geom's body).
        nv = model.nv
        masks = np.zeros((len(geoms), nv))
        for k, geom in enumerate(geoms):
            for joint in model.supports[geom.parentJoint]:
                if joint > 0:
                    idx_v, n_v = model.joints[joint].idx_v, model.joints[joint].nv
                    masks[k, idx_v : idx_v + n_v] = 1.0
        self._first = np.array([a for a, _ in pairs])
        self._second = np.array([b for _, b in pairs])
        self._masks = np.stack([masks[self._first], masks[self._second]])  # (2, pairs, nv)
        # Motion bound: a joint step Δq_j moves any point of a geom it carries by at most R_j |Δq_j|, so
        # a pair's distance shrinks by at most Σ_j (R_j [j moves a] + R_j [j moves b]) |Δq_j|.
        reach = _joint_reach(model, geoms)
        self._approach = (self._masks[0] + self._masks[1]) * reach
        # Preallocated per-cycle buffers.
        n_pairs = len(pairs)
        self._lower_bounds = np.full(n_pairs, -np.inf)  # a lower bound on each pair's distance
        self._last_q = np.zeros(model.nq)
        self._step = np.empty(nv)
        self._closing = np.empty(n_pairs)
        self._near = np.empty(n_pairs, dtype=bool)
        self._primed = False
        self._lines = np.empty((2, n_pairs, 6))  # [n; p × n] at the witness point on each geom
        self._row_masks = np.empty((2, n_pairs, nv))
        self._distances = np.empty(n_pairs)
        self._row_pairs = np.empty(n_pairs, dtype=np.intp)
        self.active_pairs = np.empty(0, dtype=np.intp)
        self.distances = np.empty(0)
        self.row_norms = np.empty(0)
        # The look-ahead check's kinematics, distances and wrench lines at q ⊕ v dt.
        self._ahead = model.createData()
        self._ahead_distances = np.empty(max_rows)
        self._ahead_lines = np.empty((2, max_rows, 6))

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    @property
    def pair_masks(self) -> np.ndarray:
        """(2, pairs, nv), read-only: 1 where joint j moves the first (row 0) or second (row 1) geom of a
        pair, 0 elsewhere — the columns a pair's damper row may use."""
        view = self._masks.view()
        view.setflags(write=False)
        return view

    @property
    def approach_bounds(self) -> np.ndarray:
        """(pairs, nv), read-only: the motion bound of the culling, Σ R_j over the joints moving either
        geom of a pair (m/rad): a joint step Δq closes the pair by at most ``approach_bounds @ |Δq|``."""
        view = self._approach.view()
        view.setflags(write=False)
        return view

    def update_placements(self, configuration: Configuration) -> None:
        """Place every geom for the configuration's current kinematics (no forward kinematics rerun)."""
        pin.updateGeometryPlacements(
            configuration.model, configuration.data, self.geometry_model, self.geometry_data
        )

    def compute_rows(self, configuration: Configuration, G: np.ndarray, h: np.ndarray) -> int:
        """Fill ``G[:k]``, ``h[:k]`` with the damper rows of the k pairs closer than d_i (k ≤ max_rows),
        each divided by the norm of its G row, and return k. ``active_pairs`` / ``distances`` /
        ``row_norms`` then name those pairs, their distances and the norms divided by."""
        self.update_placements(configuration)
        # Cull by the motion bound: only pairs whose distance bound has dropped under d_i call coal.
        q = configuration.q
        if self._primed:
            np.abs(pin.difference(configuration.model, self._last_q, q), out=self._step)
            np.dot(self._approach, self._step, out=self._closing)
            np.subtract(self._lower_bounds, self._closing, out=self._lower_bounds)
        self._last_q[:] = q
        self._primed = True
        np.less(self._lower_bounds, self.influence_distance, out=self._near)

        # Exact distances; for the pairs inside d_i, the two "wrench lines" f = [n; p × n] (witness
        # point p, normal n from the first geom to the second): nᵀ J_p v = fᵀ J v with the WORLD joint
        # Jacobian J (the velocity of the body point at the origin), on the joints moving that body.
        count = 0
        d_i = self.influence_distance
        model, data = self.geometry_model, self.geometry_data
        bounds, lines, masks, pair_masks = self._lower_bounds, self._lines, self._row_masks, self._masks
        for p in np.flatnonzero(self._near).tolist():
            result = pin.computeDistance(model, data, p)
            distance = result.min_distance
            bounds[p] = distance
            if distance < d_i:
                _wrench_lines(result, lines[:, count])
                masks[:, count] = pair_masks[:, p]
                self._distances[count] = distance
                self._row_pairs[count] = p
                count += 1
        if count > self.max_rows:  # keep the closest pairs
            keep = np.argpartition(self._distances[:count], self.max_rows - 1)[: self.max_rows]
            count = self.max_rows
            lines[:, :count] = lines[:, keep]
            masks[:, :count] = masks[:, keep]
            self._distances[:count] = self._distances[keep]
            self._row_pairs[:count] = self._row_pairs[keep]
        self.active_pairs = self._row_pairs[:count].copy()
        self.distances = self._distances[:count].copy()
        if count == 0:
            return 0

        sides = np.matmul(lines[:, :count], configuration.data.J)  # (2, k, nv): fᵀ J per side
        sides *= masks[:, :count]
        rows = G[:count]
        np.subtract(sides[0], sides[1], out=rows)
        # h = ξ (d − d_s)/(d_i − d_s); then each row is scaled to unit norm (the same half-space): rows
        # of very different size (a tube near the base moves 100× slower than the wrist) upset
        # proxqp's infeasibility test.
        norms = np.sqrt(np.einsum("ij,ij->i", rows, rows))
        moving = norms > MIN_ROW_NORM
        if not moving.all():
            # No joint velocity changes these distances (the base bracket above the table, turned only
            # about the vertical): such a row reads 0·v ≤ h and cannot shape the step, so it is dropped.
            count = int(np.count_nonzero(moving))
            G[:count] = G[: moving.size][moving]
            norms = norms[moving]
            self.active_pairs = self.active_pairs[moving]
            self.distances = self.distances[moving]
            if count == 0:
                self.row_norms = norms
                return 0
            rows = G[:count]
        self.row_norms = norms
        bound = h[:count]
        np.subtract(self.distances, self.safety_distance, out=bound)
        np.multiply(bound, self._rate, out=bound)
        np.divide(bound, norms, out=bound)
        np.divide(rows, norms[:, None], out=rows)
        return count

    def check_step(self, q_next: np.ndarray) -> list[int]:
        """The look-ahead check (module docstring): the indices k of the last rows whose pair would be
        closer than min(d_s, d_k) − LOOKAHEAD_TOLERANCE at ``q_next`` (exact distances from coal,
        after forward kinematics into a private data)."""
        model, data = self.robot.model, self._ahead
        pin.forwardKinematics(model, data, q_next)
        pin.updateGeometryPlacements(model, data, self.geometry_model, self.geometry_data)
        late = []
        d_s = self.safety_distance
        pairs, distances = self.active_pairs.tolist(), self.distances.tolist()
        for k, (p, distance) in enumerate(zip(pairs, distances, strict=True)):
            result = pin.computeDistance(self.geometry_model, self.geometry_data, p)
            self._ahead_distances[k] = result.min_distance
            if result.min_distance < min(d_s, distance) - LOOKAHEAD_TOLERANCE:
                _wrench_lines(result, self._ahead_lines[:, k])
                late.append(k)
        return late

    def lookahead_rows(
        self, q_next: np.ndarray, v: np.ndarray, dt: float, late: Sequence[int], G: np.ndarray, h: np.ndarray
    ) -> list[int]:
        """Fill ``G[:m]``, ``h[:m]`` with the rows of the ``late`` pairs of the last ``check_step``
        linearised at q⁺ = ``q_next`` (= q ⊕ v dt), each of unit norm, and return the m indices k
        (into the last rows) they are for:

            d⁺ − g (v' − v) dt ≥ d − ξ dt (d − d_s)/(d_i − d_s)
            ⇔  g v' ≤ g v + (d⁺ − d + ξ dt (d − d_s)/(d_i − d_s)) / dt

        with g = −∇d(q⁺) from the witness points at q⁺ (the sign of the damper rows). A pair no joint
        can move at q⁺ gets no row."""
        model, data = self.robot.model, self._ahead
        pin.computeJointJacobians(model, data, q_next)
        J = data.J
        filled = []
        for k in late:
            p = int(self.active_pairs[k])
            lines = self._ahead_lines[:, k]
            row = G[len(filled)]
            np.subtract((lines[0] @ J) * self._masks[0, p], (lines[1] @ J) * self._masks[1, p], out=row)
            norm = math.sqrt(float(row.dot(row)))
            if not norm > MIN_ROW_NORM:
                continue
            distance = float(self.distances[k])
            target = distance - self._rate * dt * (distance - self.safety_distance)
            h[len(filled)] = (float(row.dot(v)) + (float(self._ahead_distances[k]) - target) / dt) / norm
            row /= norm
            filled.append(k)
        return filled

    def compute_qp_inequalities(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` with ``G v ≤ h`` for the pairs closer than d_i (fresh arrays, k × nv and k; rows
        of unit norm)."""
        G = np.empty((self.max_rows, configuration.model.nv))
        h = np.empty(self.max_rows)
        count = self.compute_rows(configuration, G, h)
        return G[:count].copy(), h[:count].copy()
