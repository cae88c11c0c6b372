"""Benchmark of the differential IK against placo, pink and mink on the A-2085-06.

The end effector follows a moving 6-D target from HOME at dt = 1 ms: a 10 cm circle at 0.5 Hz in the
vertical y–z plane, centred on the start position (so t = 0 is a 10 cm step), with
the orientation turning ±17° about the tool z axis at 0.2 Hz and ±11° about its x axis at 0.13 Hz.
Scenarios:

- ``circle``: joint position and velocity limits;
- ``circle_collision``: the same plus self-collision and one keep-out box just under the circle
  (ours: self pairs + box; placo: self-collision only — its kinematics solver has no environment
  obstacle constraint; pink/mink are not run);
- ``unreachable``: the circle shifted 0.6 m out of reach along x.

Libraries: ``wbc`` is ours (:class:`wbc.ik.native.NativeIK`, every task and limit computed in C++);
``wbc_custom`` is the same problem with the frame task written in Python (:class:`PythonFrameTask`:
FrameTask's own ``compute_error`` / ``compute_jacobian``, joining the compiled QP through the custom-task
hook), so its accuracy columns repeat ``wbc``'s and its times are what a 6-D task of one's own costs;
``placo``, ``pink``, ``mink`` are the peers.

Every library gets the same weights: position cost 1/m, orientation cost 1/rad, dead-beat gain,
posture cost 1e-3/rad towards HOME, regularisation 1e-12 (placo weights are costs squared), and
LM damping 1 on the frame task (pink, mink, ours; placo has none). Timed per step (perf_counter_ns), the
libraries of a scenario interleaved step by step: set target + solve + integrate + the kinematics update
for the next step. Errors: Pinocchio FK of each library's q after the step against that step's target,
over t > 0.5 s. A reversal is a step after the first second where some joint has v_i(k) v_i(k−1) < 0
with both |v_i| > 1e-3 rad/s.
``limit_violations`` counts steps with |v_i| > v_max,i (1 + 1e-9) or q outside the joint limits.

Run: ``python -m wbc.bench.ik [--steps N] [--json FILE]`` (``teleop bench ik`` calls :func:`main`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from robots.a2085 import HOME, JOINT_NAMES, URDF_PATH
from robots.configuration import Configuration
from robots.model import load_robot
from robots.obstacles import Obstacle
from tasks import CollisionAvoidance, ConfigurationLimit, DampingTask, FrameTask, PostureTask, VelocityLimit
from wbc.ik.native import NativeIK

DT = 1e-3
EE = "end_effector"
POSTURE_COST = 1e-3
LM_DAMPING = 1.0
REGULARIZATION = 1e-12
SETTLE = 0.5  # s, errors are measured after this
REVERSAL_THRESHOLD = 1e-3  # rad/s
#: The keep-out box of ``circle_collision``: its top face 4 mm under the tool tip's lowest point, so
#: the 10 mm safety distance pushes the bottom of the circle up by ~6 mm.
BOX = Obstacle("box", "box", pos=np.array([0.5, -0.1, -0.04]), size=np.array([0.3, 0.4, 0.1]))
SCENARIOS = ("circle", "circle_collision", "unreachable")
LIBRARIES = ("wbc", "wbc_custom", "placo", "pink", "mink")

ROBOT = load_robot("a2085")
EE_ID = ROBOT.frame_id(EE)


@dataclass
class Row:
    library: str
    scenario: str
    median_us: float
    p99_us: float
    position_rms_mm: float
    position_max_mm: float
    orientation_rms_deg: float
    orientation_max_deg: float
    reversal_ratio: float
    limit_violations: int
    failed_steps: int
    min_clearance_mm: float | None = None


class Targets:
    """The moving target: precomputed poses, one per step."""

    def __init__(self, steps: int, offset: np.ndarray) -> None:
        start = Configuration(ROBOT, HOME).get_transform(EE_ID)
        t = np.arange(1, steps + 1) * DT
        phase = 2 * np.pi * 0.5 * t
        centre = start.translation + offset
        self.positions = centre + 0.1 * np.stack([np.zeros_like(t), np.cos(phase), np.sin(phase)], axis=1)
        self.rotations = []
        for tk in t:
            turn = np.array(
                [
                    np.deg2rad(11) * np.sin(2 * np.pi * 0.13 * tk),
                    0.0,
                    np.deg2rad(17) * np.sin(2 * np.pi * 0.2 * tk),
                ]
            )
            self.rotations.append(start.rotation @ pin.exp3(turn))
        self.homogeneous = []
        for p, R in zip(self.positions, self.rotations, strict=True):
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = R, p
            self.homogeneous.append(M)


class PythonFrameTask(FrameTask):
    """FrameTask's equations evaluated in Python: any subclass of a built-in task runs through the
    custom-task hook (``fill_weighted_rows`` from ``compute_error`` and ``compute_jacobian``, which read
    the configuration's kinematics), so this is a task of one's own with a known answer."""


# ------------------------------------------------------------------------------------------ runners
# Each runner builds its solver once and returns step(k) -> q after step k (timed by the caller).


def wbc_runner(
    targets: Targets, collision: bool, frame_task: type[FrameTask] = FrameTask
) -> tuple[Callable[[int], np.ndarray], dict]:
    """Ours, with the built-in frame task (``wbc``) or ``frame_task=PythonFrameTask`` (``wbc_custom``)."""
    config = Configuration(ROBOT, HOME)
    frame = frame_task(EE, 1.0, 1.0, lm_damping=LM_DAMPING)
    frame.set_target_from_configuration(config)
    avoidance = CollisionAvoidance(ROBOT, [BOX]) if collision else None
    ik = NativeIK(
        config, [frame, PostureTask(POSTURE_COST, target=HOME), DampingTask(1e-6)],
        [VelocityLimit(ROBOT.limits), ConfigurationLimit(ROBOT.limits)], avoidance,
        regularization=REGULARIZATION,
    )  # fmt: skip
    state = {"failed": 0}

    def step(k: int) -> np.ndarray:
        frame.set_target(targets.positions[k], targets.rotations[k])
        result = ik.solve(config, DT, integrate=True)
        if not result.ok:
            state["failed"] += 1
        return config.q

    return step, state


def placo_runner(targets: Targets, collision: bool) -> tuple[Callable[[int], np.ndarray], dict]:
    import placo

    flags = 0 if collision else placo.Flags.ignore_collisions
    robot = placo.RobotWrapper(str(URDF_PATH), flags)
    if collision:
        avoidance = CollisionAvoidance(ROBOT, [], self_collision=True)
        names = [tuple(name.removesuffix("_0") for name in pair.split("|")) for pair in avoidance.pair_names]
        pairs_file = Path(f"/tmp/bench_ik_placo_pairs_{id(robot)}.json")
        pairs_file.write_text(json.dumps(names))
        robot.load_collision_pairs(str(pairs_file))
        pairs_file.unlink()
    for name, value in zip(JOINT_NAMES, HOME, strict=True):
        robot.set_joint(name, value)
    robot.update_kinematics()
    solver = placo.KinematicsSolver(robot)
    solver.mask_fbase(True)
    solver.dt = DT
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(True)
    solver.problem.regularization = REGULARIZATION
    frame = solver.add_frame_task(EE, robot.get_T_world_frame(EE))
    frame.configure("ee", "soft", 1.0, 1.0)
    posture = solver.add_joints_task()
    posture.set_joints(dict(zip(JOINT_NAMES, HOME, strict=True)))
    posture.configure("posture", "soft", POSTURE_COST**2)
    if collision:
        constraint = solver.add_avoid_self_collisions_constraint()
        constraint.configure("self_collisions", "hard", 1.0)
        constraint.self_collisions_margin = 0.01  # our d_s
        constraint.self_collisions_trigger = 0.05  # our d_i
    state = {"failed": 0}
    offset = robot.get_joint_offset(JOINT_NAMES[0])

    def step(k: int) -> np.ndarray:
        frame.T_world_frame = targets.homogeneous[k]
        try:
            solver.solve(True)
        except RuntimeError:
            state["failed"] += 1
        robot.update_kinematics()
        return robot.state.q[offset : offset + 6]

    return step, state


def solve_and_integrate(
    solve_ik: Callable, configuration: Any, tasks: list, limits: list, state: dict
) -> np.ndarray:
    """One pink or mink step (their ``solve_ik`` take the same arguments): daqp, then integrate; a
    failure is counted and leaves the arm still."""
    try:
        velocity = solve_ik(configuration, tasks, DT, solver="daqp", damping=REGULARIZATION, limits=limits)
        configuration.integrate_inplace(velocity, DT)
    except Exception:  # noqa: BLE001 — count any failure, keep the arm still
        state["failed"] += 1
    return configuration.q


def pink_runner(targets: Targets, collision: bool) -> tuple[Callable[[int], np.ndarray], dict]:
    import pink
    from pink.limits import ConfigurationLimit as PinkConfigurationLimit
    from pink.limits import VelocityLimit as PinkVelocityLimit
    from pink.tasks import FrameTask as PinkFrameTask
    from pink.tasks import PostureTask as PinkPostureTask

    model = ROBOT.model
    configuration = pink.Configuration(model, model.createData(), HOME.copy())
    frame = PinkFrameTask(EE, position_cost=1.0, orientation_cost=1.0, lm_damping=LM_DAMPING)
    posture = PinkPostureTask(cost=POSTURE_COST)
    posture.set_target(HOME.copy())
    limits = [PinkConfigurationLimit(model), PinkVelocityLimit(model)]
    tasks = [frame, posture]
    state = {"failed": 0}

    def step(k: int) -> np.ndarray:
        frame.set_target(pin.SE3(targets.rotations[k], targets.positions[k]))
        return solve_and_integrate(pink.solve_ik, configuration, tasks, limits, state)

    return step, state


def mink_runner(targets: Targets, collision: bool) -> tuple[Callable[[int], np.ndarray], dict]:
    import mink

    from robots.mujoco_model import EE_SITE, arm_model

    model = arm_model()
    configuration = mink.Configuration(model, HOME.copy())
    frame = mink.FrameTask(EE_SITE, "site", position_cost=1.0, orientation_cost=1.0, lm_damping=LM_DAMPING)
    posture = mink.PostureTask(model, cost=POSTURE_COST)
    posture.set_target(HOME.copy())
    velocities = dict(zip(JOINT_NAMES, ROBOT.limits.velocity, strict=True))
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, velocities)]
    tasks = [frame, posture]
    state = {"failed": 0}

    def step(k: int) -> np.ndarray:
        frame.set_target(
            mink.SE3.from_rotation_and_translation(
                mink.SO3.from_matrix(targets.rotations[k]), targets.positions[k]
            )
        )
        return solve_and_integrate(mink.solve_ik, configuration, tasks, limits, state)

    return step, state


def wbc_custom_runner(targets: Targets, collision: bool) -> tuple[Callable[[int], np.ndarray], dict]:
    return wbc_runner(targets, collision, PythonFrameTask)


RUNNERS = {
    "wbc": wbc_runner,
    "wbc_custom": wbc_custom_runner,
    "placo": placo_runner,
    "pink": pink_runner,
    "mink": mink_runner,
}


# ------------------------------------------------------------------------------------------ measuring


def min_clearance(avoidance: CollisionAvoidance, config: Configuration) -> float:
    """The smallest distance over every pair of ``avoidance`` (no culling), from coal."""
    avoidance.update_placements(config)
    return min(
        pin.computeDistance(avoidance.geometry_model, avoidance.geometry_data, k).min_distance
        for k in range(avoidance.n_pairs)
    )


def run(libraries: list[str], scenario: str, steps: int) -> list[Row]:
    """The libraries on one scenario, interleaved: step k of each in turn, the order rotating with k, so
    that the machine's drift and each step's cache state fall on all of them alike."""
    offset = np.array([0.6, 0.0, 0.0]) if scenario == "unreachable" else np.zeros(3)
    collision = scenario == "circle_collision"
    targets = Targets(steps, offset)
    runners = [RUNNERS[library](targets, collision) for library in libraries]
    times = np.empty((len(libraries), steps))
    qs = np.empty((len(libraries), steps, 6))
    clock = time.perf_counter_ns
    n = len(libraries)
    for k in tqdm(range(steps), desc=f"{scenario:17s}", file=sys.stderr, leave=False, mininterval=0.5):
        for turn in range(n):
            i = (k + turn) % n
            start = clock()
            q = runners[i][0](k)
            times[i, k] = clock() - start
            qs[i, k] = q
    return [
        measure(library, scenario, targets, qs[i], times[i] * 1e-3, runners[i][1]["failed"], collision)
        for i, library in enumerate(libraries)
    ]


def measure(library, scenario, targets, qs, times_us, failed, collision) -> Row:
    config = Configuration(ROBOT, HOME)
    settle = int(SETTLE / DT)
    position_errors, orientation_errors = [], []
    limits = ROBOT.limits
    velocities = np.diff(np.vstack([HOME, qs]), axis=0) / DT
    violations = int(
        np.sum(
            np.any(np.abs(velocities) > limits.velocity * (1 + 1e-9), axis=1)
            | np.any((qs < limits.position_lower) | (qs > limits.position_upper), axis=1)
        )
    )
    avoidance = CollisionAvoidance(ROBOT, [BOX]) if collision else None
    clearance = math.inf
    for k in range(settle, len(qs)):
        config.update(qs[k])
        pose = config.get_transform(EE_ID)
        position_errors.append(np.linalg.norm(pose.translation - targets.positions[k]))
        orientation_errors.append(np.linalg.norm(pin.log3(pose.rotation @ targets.rotations[k].T)))
        if avoidance is not None:
            clearance = min(clearance, min_clearance(avoidance, config))
    position_errors, orientation_errors = np.array(position_errors), np.array(orientation_errors)
    v, previous = velocities[1:], velocities[:-1]
    big = (np.abs(v) > REVERSAL_THRESHOLD) & (np.abs(previous) > REVERSAL_THRESHOLD)
    reversals = ((v * previous < 0) & big).any(axis=1)[int(1.0 / DT) - 1 :]
    return Row(
        library=library,
        scenario=scenario,
        median_us=float(np.median(times_us)),
        p99_us=float(np.percentile(times_us, 99)),
        position_rms_mm=float(1e3 * np.sqrt(np.mean(position_errors**2))),
        position_max_mm=float(1e3 * position_errors.max()),
        orientation_rms_deg=float(np.rad2deg(np.sqrt(np.mean(orientation_errors**2)))),
        orientation_max_deg=float(np.rad2deg(orientation_errors.max())),
        reversal_ratio=float(reversals.mean()),
        limit_violations=violations,
        failed_steps=failed,
        min_clearance_mm=float(1e3 * clearance) if collision else None,
    )


def floor(steps: int) -> dict[str, float]:
    """The machine's floor for a step driven from Python: the kinematics update alone through Pinocchio's
    bindings (computeJointJacobians + updateFramePlacements) along the circle, median and p99 in µs."""
    model, data = ROBOT.model, ROBOT.model.createData()
    q = HOME.copy()
    kinematics = np.empty(steps)
    clock = time.perf_counter_ns
    for k in range(steps):
        q[:] = HOME + 0.1 * np.sin(k * 1e-3)
        start = clock()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        kinematics[k] = clock() - start
    return {
        "kinematics_median_us": float(np.median(kinematics) * 1e-3),
        "kinematics_p99_us": float(np.percentile(kinematics, 99) * 1e-3),
    }


def breakdown(steps: int) -> dict[str, float]:
    """Median µs of the pieces of our step on the circle: the kernel call alone (kinematics + rows + QP,
    no Python around it), NativeIK.solve, with collision, and with the frame task written in Python
    (PythonFrameTask through the hook: the Python kinematics, its rows and the same kernel call); of that
    custom task, its rows alone (``fill_weighted_rows``, kinematics already computed); the target update
    (FrameTask.set_target, with its checks); and NativeIK.solve integrating the configuration in the
    same call, the bench's own step without its target update."""
    targets = Targets(steps, np.zeros(3))
    config = Configuration(ROBOT, HOME)
    frame = FrameTask(EE, 1.0, 1.0, lm_damping=LM_DAMPING)
    custom_frame = PythonFrameTask(EE, 1.0, 1.0, lm_damping=LM_DAMPING)
    posture = PostureTask(POSTURE_COST, target=HOME)
    limits = [VelocityLimit(ROBOT.limits), ConfigurationLimit(ROBOT.limits)]
    native = NativeIK(config, [frame, posture], limits, regularization=REGULARIZATION)
    native_guarded = NativeIK(
        config, [frame, posture], limits, CollisionAvoidance(ROBOT, [BOX]), regularization=REGULARIZATION
    )
    native_custom = NativeIK(config, [custom_frame, posture], limits, regularization=REGULARIZATION)
    kernel = native.kernel  # timed bare, once NativeIK has handed it the weights
    frame.set_target_from_configuration(config)
    native.solve(config, DT)
    A, b = np.empty((6, 6)), np.empty(6)
    names = (
        "native_kernel",
        "native_solve",
        "native_solve_collision",
        "native_solve_custom",
        "custom_task_rows",
        "set_target",
        "native_solve_integrate",
    )
    samples = {name: np.empty(steps) for name in names}
    clock = time.perf_counter_ns
    for k in range(steps):
        custom_frame.set_target(targets.positions[k], targets.rotations[k])
        t0 = clock()
        frame.set_target(targets.positions[k], targets.rotations[k])
        t1 = clock()
        kernel.solve(config.q, DT)
        t2 = clock()
        native_guarded.solve(config, DT)
        t3 = clock()
        native_custom.solve(config, DT)
        t4 = clock()
        custom_frame.fill_weighted_rows(config, A, b)
        t5 = clock()
        native.solve(config, DT)
        t6 = clock()
        native.solve(config, DT, integrate=True)
        t7 = clock()
        pieces = (t2 - t1, t6 - t5, t3 - t2, t4 - t3, t5 - t4, t1 - t0, t7 - t6)
        for name, duration in zip(names, pieces, strict=True):
            samples[name][k] = duration
    return {f"{name}_median_us": float(np.median(values) * 1e-3) for name, values in samples.items()}


def print_table(rows: list[Row]) -> None:
    header = (
        f"{'library':10s} {'scenario':17s} {'median µs':>9s} {'p99 µs':>8s} {'pos RMS mm':>10s} "
        f"{'pos max mm':>10s} {'ori RMS °':>9s} {'ori max °':>9s} {'reversal':>8s} {'viol.':>5s} "
        f"{'fail':>5s} {'clear. mm':>9s}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        clearance = f"{r.min_clearance_mm:9.2f}" if r.min_clearance_mm is not None else f"{'':9s}"
        print(
            f"{r.library:10s} {r.scenario:17s} {r.median_us:9.1f} {r.p99_us:8.1f} {r.position_rms_mm:10.4f} "
            f"{r.position_max_mm:10.4f} {r.orientation_rms_deg:9.5f} {r.orientation_max_deg:9.5f} "
            f"{r.reversal_ratio:8.4f} {r.limit_violations:5d} {r.failed_steps:5d} {clearance}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wbc.bench.ik", description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="control steps per run (default 5000 = 5 s)")
    parser.add_argument("--json", type=Path, help="write the rows, floor and breakdown to this JSON file")
    parser.add_argument("--libraries", nargs="+", choices=LIBRARIES, default=list(LIBRARIES))
    parser.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    args = parser.parse_args(argv)
    if args.steps < 1200:
        parser.error("--steps must be at least 1200 (errors from 0.5 s, reversals from 1 s)")
    rows = []
    for scenario in args.scenarios:
        # pink and mink are not run with collision: see the module docstring.
        skipped = ("pink", "mink") if scenario == "circle_collision" else ()
        libraries = [library for library in args.libraries if library not in skipped]
        rows += run(libraries, scenario, args.steps)
    print_table(rows)
    our_floor = floor(args.steps)
    pieces = breakdown(args.steps)
    print(
        "\nfloor (Pinocchio kinematics through Python): "
        + ", ".join(f"{k} {v:.2f}" for k, v in our_floor.items())
    )
    print(
        "our step, median µs by piece: "
        + ", ".join(f"{k.removesuffix('_median_us')} {v:.2f}" for k, v in pieces.items())
    )
    if args.json:
        args.json.write_text(
            json.dumps({"rows": [asdict(r) for r in rows], "floor": our_floor, "breakdown": pieces}, indent=2)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
