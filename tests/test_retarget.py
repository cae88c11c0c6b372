"""Motion retargeting: frame alignment, pose and joint retargeters, clutch, start-up, bad input."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from retarget import (
    FrameAlignment,
    JointRetargeter,
    OrientationMode,
    Pose,
    PoseRetargeter,
    Rejection,
    SampleGate,
    _retarget_kernel,
    rotation_defect,
)
from robots.interfaces import BUTTON_AUX, BUTTON_CLUTCH, MasterSample

S = 2.5  # default position scale
RNG = np.random.default_rng(7)


def sample(t, p=(0.0, 0.0, 0.0), rotation=None, clutch=True, joints=(0.0, 0.0, 0.0), buttons=0):
    return MasterSample(
        t=t,
        position=np.array(p, dtype=float),
        rotation=np.eye(3) if rotation is None else np.array(rotation, dtype=float),
        joint_angles=np.array(joints, dtype=float),
        buttons=(BUTTON_CLUTCH if clutch else 0) | buttons,
    )


def random_rotation():
    return pin.exp3(RNG.uniform(-math.pi, math.pi, 3) * 0.6)


def rotation_angle(r):
    return float(np.linalg.norm(pin.log3(r)))


def slave_pose():
    return Pose(position=np.array([0.35, -0.05, 0.30]), rotation=random_rotation())


# --- FrameAlignment --------------------------------------------------------------------------------


def test_default_alignment_maps_operator_axes_onto_robot_axes():
    r = FrameAlignment().rotation
    np.testing.assert_array_equal(r, [[0, 0, -1], [-1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(r @ [0, 0, -1], [1, 0, 0])  # push away → robot +x
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1])  # lift → robot +z
    np.testing.assert_allclose(r @ [1, 0, 0], [0, -1, 0])  # operator's right → robot −y
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-15)
    assert FrameAlignment().position_scale == S


@pytest.mark.parametrize(
    "rotation",
    [
        np.diag([1.0, 1.0, -1.0]),  # reflection, det −1
        1.001 * np.eye(3),  # not orthonormal
        np.array([[1.0, 1e-3, 0], [0, 1, 0], [0, 0, 1]]),  # sheared
        np.full((3, 3), np.nan),
        np.eye(2),
    ],
)
def test_alignment_rejects_non_rotations(rotation):
    with pytest.raises(ValueError, match="rotation"):
        FrameAlignment(rotation=rotation)


@pytest.mark.parametrize("scale", [0.0, -1.0, math.nan, math.inf])
def test_alignment_rejects_bad_scale(scale):
    with pytest.raises(ValueError, match="position_scale"):
        FrameAlignment(position_scale=scale)


def test_alignment_rotation_is_copied_and_frozen():
    source = np.eye(3)
    alignment = FrameAlignment(rotation=source)
    source[0, 0] = 5.0
    assert alignment.rotation[0, 0] == 1.0
    with pytest.raises(ValueError):
        alignment.rotation[0, 0] = 2.0


def test_rotation_defect_agrees_with_numpy():
    for _ in range(50):
        m = random_rotation() + RNG.normal(size=(3, 3)) * RNG.choice([0.0, 1e-7, 1e-2])
        gram_error = float(np.max(np.abs(m.T @ m - np.eye(3))))
        expected = max(gram_error, abs(float(np.linalg.det(m)) - 1.0))
        assert rotation_defect(m) == pytest.approx(expected, rel=1e-9, abs=1e-15)
    assert rotation_defect(np.diag([1.0, 1.0, -1.0])) == pytest.approx(2.0)


# --- PoseRetargeter: start-up ------------------------------------------------------------------------


@pytest.mark.parametrize("clutch", [False, True])
def test_first_targets_are_the_measured_slave_pose_whatever_the_master_says(clutch):
    rt = PoseRetargeter()
    pose = slave_pose()
    target = rt.update(None, pose)
    np.testing.assert_array_equal(target.position, pose.position)
    np.testing.assert_array_equal(target.rotation, pose.rotation)
    # The first sample is far from anything (the study's jump came from exactly this instant).
    target = rt.update(sample(0.001, p=(0.2, -0.1, 0.15), rotation=random_rotation(), clutch=clutch), pose)
    np.testing.assert_array_equal(target.position, pose.position)
    np.testing.assert_array_equal(target.rotation, pose.rotation)
    assert target.engaged is clutch and target.just_engaged is clutch


def test_before_engagement_the_target_tracks_the_measured_pose():
    rt = PoseRetargeter()
    pose = slave_pose()
    for k in range(5):
        pose.position[2] += 0.01  # the arm is still settling (e.g. moving to home)
        target = rt.update(sample(0.001 * (k + 1), p=(0.01 * k, 0, 0), clutch=False), pose)
        np.testing.assert_array_equal(target.position, pose.position)
    assert not target.engaged


# --- PoseRetargeter: scaling and alignment ----------------------------------------------------------

# Touch axis displacement → expected robot displacement for the default alignment (hand-derived).
AXIS_CASES = [
    ((1, 0, 0), (0, -1, 0)),
    ((-1, 0, 0), (0, 1, 0)),
    ((0, 1, 0), (0, 0, 1)),
    ((0, -1, 0), (0, 0, -1)),
    ((0, 0, 1), (-1, 0, 0)),
    ((0, 0, -1), (1, 0, 0)),
]


@pytest.mark.parametrize("master_axis, robot_axis", AXIS_CASES)
def test_master_displacements_map_scaled_and_aligned(master_axis, robot_axis):
    rt = PoseRetargeter()
    pose = slave_pose()
    p_m0 = np.array([0.01, -0.02, 0.03])
    rt.update(sample(0.001, p=p_m0), pose)
    d = 0.012
    target = rt.update(sample(0.002, p=p_m0 + d * np.array(master_axis)), pose)
    np.testing.assert_allclose(target.position - pose.position, S * d * np.array(robot_axis), atol=1e-15)
    np.testing.assert_allclose(target.rotation, pose.rotation, atol=1e-14)


def test_custom_scale_and_rotation_are_honoured():
    rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rt = PoseRetargeter(FrameAlignment(rotation=rz90, position_scale=0.5))
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    target = rt.update(sample(0.002, p=(0.02, 0.0, 0.0)), pose)
    np.testing.assert_allclose(target.position - pose.position, [0.0, 0.01, 0.0], atol=1e-15)


# --- PoseRetargeter: orientation --------------------------------------------------------------------


def test_full_mode_maps_stylus_rotations_as_rotations_about_the_aligned_axis():
    alignment = FrameAlignment()
    for _ in range(20):
        rt = PoseRetargeter(alignment)
        pose = slave_pose()
        r_m0 = random_rotation()
        rt.update(sample(0.001, rotation=r_m0), pose)
        axis = RNG.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = RNG.uniform(0.05, 3.0)
        r_m = pin.exp3(angle * axis) @ r_m0  # rotated by `angle` about a Touch-base axis
        target = rt.update(sample(0.002, rotation=r_m), pose)
        increment = target.rotation @ pose.rotation.T
        log = pin.log3(increment)
        assert np.linalg.norm(log) == pytest.approx(angle, abs=1e-9)
        np.testing.assert_allclose(log / np.linalg.norm(log), alignment.rotation @ axis, atol=1e-9)
        np.testing.assert_allclose(target.rotation.T @ target.rotation, np.eye(3), atol=1e-12)


def test_full_mode_yaw_of_the_stylus_yaws_the_tool_about_robot_vertical():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    target = rt.update(sample(0.002, rotation=pin.exp3(np.array([0.0, 0.3, 0.0]))), pose)  # about Touch y
    np.testing.assert_allclose(pin.log3(target.rotation @ pose.rotation.T), [0.0, 0.0, 0.3], atol=1e-12)


def test_full_mode_is_the_module_docstrings_map_at_random_anchors():
    """The compiled, factored map against the unfactored formulas of the module docstring,
    p_t = p_s0 + s R_rm (p_m − p_m0) and R_t = (R_rm (R_m R_m0ᵀ) R_rmᵀ) R_s0, for random alignments,
    scales, anchors and stylus poses."""
    for _ in range(30):
        alignment_rotation, scale = random_rotation(), RNG.uniform(0.5, 4.0)
        rt = PoseRetargeter(FrameAlignment(rotation=alignment_rotation, position_scale=scale))
        pose = Pose(position=RNG.uniform(-0.4, 0.4, 3), rotation=random_rotation())
        p0, r0 = RNG.uniform(-0.05, 0.05, 3), random_rotation()
        rt.update(sample(0.001, p=p0, rotation=r0), pose)
        p, r = RNG.uniform(-0.05, 0.05, 3), random_rotation()
        target = rt.update(sample(0.002, p=p, rotation=r), pose)
        np.testing.assert_allclose(
            target.position, pose.position + scale * alignment_rotation @ (p - p0), atol=1e-14
        )
        expected = alignment_rotation @ (r @ r0.T) @ alignment_rotation.T @ pose.rotation
        np.testing.assert_allclose(target.rotation, expected, atol=1e-12)


def test_position_mode_keeps_the_engagement_orientation():
    rt = PoseRetargeter(FrameAlignment(orientation_mode=OrientationMode.POSITION))
    pose = slave_pose()
    rt.update(sample(0.001, rotation=random_rotation()), pose)
    target = rt.update(sample(0.002, p=(0.01, 0.0, 0.0), rotation=random_rotation()), pose)
    np.testing.assert_array_equal(target.rotation, pose.rotation)
    np.testing.assert_allclose(target.position - pose.position, [0.0, -S * 0.01, 0.0], atol=1e-15)


def test_tool_axis_mode_follows_the_axis_and_holds_the_twist():
    alignment = FrameAlignment(orientation_mode=OrientationMode.TOOL_AXIS)
    for _ in range(20):
        rt = PoseRetargeter(alignment)
        pose = slave_pose()
        r_m0 = random_rotation()
        rt.update(sample(0.001, rotation=r_m0), pose)
        increment_m = random_rotation()
        target = rt.update(sample(0.002, rotation=increment_m @ r_m0), pose)
        mapped = alignment.rotation @ increment_m @ alignment.rotation.T
        z0 = pose.rotation[:, 2]
        np.testing.assert_allclose(target.rotation[:, 2], mapped @ z0, atol=1e-12)
        swing = pin.log3(target.rotation @ pose.rotation.T)
        assert abs(float(np.dot(swing, z0))) < 1e-9  # no twist about the tool axis
        expected = math.acos(np.clip(np.dot(z0, mapped @ z0), -1.0, 1.0))
        assert np.linalg.norm(swing) == pytest.approx(expected, abs=1e-9)


def test_tool_axis_mode_ignores_a_pure_twist_about_the_mapped_tool_axis():
    alignment = FrameAlignment(orientation_mode=OrientationMode.TOOL_AXIS)
    rt = PoseRetargeter(alignment)
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    touch_tool_axis = alignment.rotation.T @ pose.rotation[:, 2]
    target = rt.update(sample(0.002, rotation=pin.exp3(1.2 * touch_tool_axis)), pose)
    np.testing.assert_allclose(target.rotation, pose.rotation, atol=1e-12)


def test_swing_rotation_handles_parallel_and_antiparallel_axes():
    out = np.zeros((3, 3))
    for a in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.0, 0.8])):
        _retarget_kernel.swing(a, a, out)
        np.testing.assert_allclose(out, np.eye(3), atol=1e-15)
        _retarget_kernel.swing(a, -a, out)
        np.testing.assert_allclose(out @ a, -a, atol=1e-12)
        np.testing.assert_allclose(out.T @ out, np.eye(3), atol=1e-12)
        assert np.linalg.det(out) == pytest.approx(1.0)


def test_swing_rotation_is_the_smallest_turn_between_the_axes():
    """R a = b, about the axis a × b, by the angle between them (Rodrigues' formula against the geometry,
    on random pairs)."""
    rng = np.random.default_rng(11)
    out = np.zeros((3, 3))
    for _ in range(50):
        a, b = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        _retarget_kernel.swing(a, b, out)
        np.testing.assert_allclose(out @ a, b, atol=1e-12)
        axis = np.cross(a, b) / np.linalg.norm(np.cross(a, b))
        np.testing.assert_allclose(out @ axis, axis, atol=1e-12)  # the axis is fixed
        assert rotation_angle(out) == pytest.approx(np.arccos(np.clip(a @ b, -1, 1)), abs=1e-9)


# --- PoseRetargeter: clutch ---------------------------------------------------------------------------


def pose_step(p, r):
    return float(np.linalg.norm(p[0] - p[1])), rotation_angle(r[0].T @ r[1])


def test_clutch_engage_release_reengage_never_steps_the_target():
    """The slave follows the target perfectly; the master is moved far while released."""
    rt = PoseRetargeter()
    pose = slave_pose()
    t = 0.0
    previous = (pose.position.copy(), pose.rotation.copy())
    script = (
        [(False, np.zeros(3), np.eye(3))] * 3
        + [
            (True, np.array([0.001 * k, 0.0005 * k, -0.002 * k]), pin.exp3(np.array([0.0, 0.01 * k, 0.0])))
            for k in range(30)
        ]
        + [(False, np.array([0.1, -0.08, 0.05]) * k / 20, random_rotation()) for k in range(20)]
        + [
            (True, np.array([0.1, -0.08, 0.05]) + 0.001 * k, pin.exp3(np.array([0.02 * k, 0.0, 0.0])))
            for k in range(30)
        ]
        + [(False, np.zeros(3), np.eye(3))] * 5
        + [(True, np.array([-0.05, 0.02, 0.01]), random_rotation())] * 3
    )
    was_engaged = False
    engagement_instants = 0
    for clutch, p, r in script:
        t += 0.001
        target = rt.update(sample(t, p=p, rotation=r, clutch=clutch), pose)
        dp, dr = pose_step((previous[0], target.position), (previous[1], target.rotation))
        if target.engaged != was_engaged:  # engagement or release instant
            assert dp < 1e-9 and dr < 1e-9
        if not target.engaged:
            assert dp < 1e-12 and dr < 1e-12  # released: frozen however far the master goes
        engagement_instants += target.just_engaged
        was_engaged = target.engaged
        previous = (target.position.copy(), target.rotation.copy())
        pose.position[:] = target.position  # a perfect follower
        pose.rotation[:] = target.rotation
    assert engagement_instants == 3
    assert rt.counters.engagements == 3
    assert rt.counters.accepted == len(script)


def test_engagement_reanchors_on_the_measured_pose_and_moves_relative_from_there():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(0.001, p=(0.0, 0.0, 0.0)), pose)
    held = rt.update(sample(0.002, p=(0.0, 0.01, 0.0)), pose).position.copy()
    rt.update(sample(0.003, p=(0.0, 0.01, 0.0), clutch=False), pose)
    # Released: the slave sagged 3 mm (it never reached the target); the target holds regardless.
    lagging = Pose(
        position=held - [0.0, 0.0, 0.003], rotation=pose.rotation @ pin.exp3(np.array([0.01, 0, 0]))
    )
    target = rt.update(sample(0.004, p=(0.1, 0.1, 0.1), clutch=False), lagging)
    np.testing.assert_array_equal(target.position, held)
    target = rt.update(sample(0.005, p=(0.1, 0.1, 0.1)), lagging)
    assert target.just_engaged
    np.testing.assert_array_equal(target.position, lagging.position)  # exactly where the slave is
    np.testing.assert_array_equal(target.rotation, lagging.rotation)
    target = rt.update(sample(0.006, p=(0.1, 0.1, 0.1 - 0.004)), lagging)
    assert not target.just_engaged
    np.testing.assert_allclose(target.position, lagging.position + [S * 0.004, 0.0, 0.0], atol=1e-15)


# --- PoseRetargeter: bad input ----------------------------------------------------------------------


def bad_samples(t_last):
    nan_p = sample(t_last + 1.0)
    nan_p.position[1] = np.nan
    inf_r = sample(t_last + 1.0)
    inf_r.rotation[0, 0] = np.inf
    nan_t = sample(np.nan)
    nan_j = sample(t_last + 1.0)
    nan_j.joint_angles[0] = np.nan
    far = sample(t_last + 1.0, p=(0.3, 0.3, 0.3))
    big_joint = sample(t_last + 1.0, joints=(0.0, 4.0, 0.0))
    scaled = sample(t_last + 1.0, rotation=1.01 * np.eye(3))
    mirrored = sample(t_last + 1.0, rotation=np.diag([1.0, -1.0, 1.0]))
    return [
        (nan_p, Rejection.NON_FINITE),
        (inf_r, Rejection.NON_FINITE),
        (nan_t, Rejection.NON_FINITE),
        (nan_j, Rejection.NON_FINITE),
        (far, Rejection.OUT_OF_RANGE),
        (big_joint, Rejection.OUT_OF_RANGE),
        (scaled, Rejection.BAD_ROTATION),
        (mirrored, Rejection.BAD_ROTATION),
        (sample(t_last - 0.0005, p=(0.01, 0, 0)), Rejection.STALE),
        (sample(t_last, p=(0.01, 0, 0)), Rejection.DUPLICATE),
    ]


def test_each_bad_sample_is_rejected_counted_and_leaves_the_target_alone():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    before = rt.update(sample(0.002, p=(0.0, 0.004, 0.0), rotation=pin.exp3(np.array([0.1, 0, 0]))), pose)
    before = (before.position.copy(), before.rotation.copy())
    for k, (bad, reason) in enumerate(bad_samples(0.002)):
        target = rt.update(bad, pose)
        np.testing.assert_array_equal(target.position, before[0])
        np.testing.assert_array_equal(target.rotation, before[1])
        assert target.engaged and not target.just_engaged
        assert rt.counters.last_rejection is reason
        assert getattr(rt.counters, reason.value) >= 1
        assert rt.counters.rejected == k + 1
    assert rt.counters.non_finite == 4 and rt.counters.out_of_range == 2 and rt.counters.bad_rotation == 2
    assert rt.counters.stale == 1 and rt.counters.duplicate == 1
    # The next good sample continues from the original anchor: no jump from the rejections.
    target = rt.update(sample(0.003, p=(0.0, 0.006, 0.0)), pose)
    np.testing.assert_allclose(target.position, pose.position + [0.0, 0.0, S * 0.006], atol=1e-15)


def test_rejection_codes_and_modes_are_the_kernels_by_name():
    """The kernel's code for each bad sample is the kernel member named like the Python reason, the gate
    turns it into that reason, and both sides have the same names (ADMITTED aside), for the rejection
    reasons and for the orientation modes: reordering an enum on either side cannot remap one."""
    from retarget import pose_retargeter, sample_gate

    kernel_rejections = _retarget_kernel.Rejection.__members__
    assert set(kernel_rejections) == {reason.name for reason in Rejection} | {"ADMITTED"}
    gate = SampleGate()
    for bad, reason in bad_samples(0.002):
        code = _retarget_kernel.rejection(
            bad.t, 0.002, bad.position, bad.rotation, bad.joint_angles, gate.max_position_norm,
            gate.max_joint_angle, gate.rotation_tolerance, True,
        )  # fmt: skip
        assert code == int(kernel_rejections[reason.name])
        assert sample_gate.REJECTIONS[code] is reason
    good = sample(0.003)
    code = _retarget_kernel.rejection(
        good.t, 0.002, good.position, good.rotation, good.joint_angles, 0.5, 3.0, 1e-4, True
    )
    assert code == int(kernel_rejections["ADMITTED"]) and sample_gate.REJECTIONS[code] is None
    kernel_modes = _retarget_kernel.OrientationMode.__members__
    assert set(kernel_modes) == {mode.name for mode in OrientationMode}
    for mode, code in pose_retargeter.MODES.items():
        assert code is kernel_modes[mode.name]


def test_bad_first_samples_never_engage():
    rt = PoseRetargeter()
    pose = slave_pose()
    for bad, _ in bad_samples(0.0)[:8]:
        target = rt.update(bad, pose)
        assert not target.engaged
        np.testing.assert_array_equal(target.position, pose.position)
        np.testing.assert_array_equal(target.rotation, pose.rotation)
    assert rt.counters.engagements == 0 and rt.counters.accepted == 0


def test_missing_samples_hold_and_are_counted():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    held = rt.update(sample(0.002, p=(0.01, 0, 0)), pose).position.copy()
    for _ in range(3):
        np.testing.assert_array_equal(rt.update(None, pose).position, held)
    assert rt.counters.missing == 3


def test_slightly_non_orthonormal_stylus_rotation_is_accepted_and_cleaned():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    noisy = pin.exp3(np.array([0.2, -0.1, 0.3])) + 2e-5 * RNG.normal(size=(3, 3))
    target = rt.update(sample(0.002, rotation=noisy), pose)
    assert rt.counters.rejected == 0
    np.testing.assert_allclose(target.rotation.T @ target.rotation, np.eye(3), atol=1e-13)
    assert np.linalg.det(target.rotation) == pytest.approx(1.0, abs=1e-13)


def test_bad_slave_pose_raises_and_keeps_state():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(0.001), pose)
    bad = Pose(position=np.array([np.nan, 0.0, 0.0]), rotation=np.eye(3))
    with pytest.raises(ValueError, match="slave_pose"):
        rt.update(sample(0.002, p=(0.01, 0, 0)), bad)
    with pytest.raises(ValueError, match="slave_pose"):
        rt.update(sample(0.002, p=(0.01, 0, 0)), Pose(position=np.zeros(2)))
    assert rt.counters.accepted == 1
    target = rt.update(sample(0.002, p=(0.01, 0, 0)), pose)  # t = 0.002 is still new
    np.testing.assert_allclose(target.position, pose.position + [0.0, -S * 0.01, 0.0], atol=1e-15)


def test_reset_returns_to_start_up_and_accepts_a_restarted_clock():
    rt = PoseRetargeter()
    pose = slave_pose()
    rt.update(sample(5.0), pose)
    rt.update(sample(5.001, p=(0.02, 0, 0)), pose)
    rt.reset()
    moved = Pose(position=pose.position + 0.05, rotation=pose.rotation)
    target = rt.update(sample(0.001, p=(0.1, 0, 0), clutch=False), moved)
    assert rt.counters.stale == 0
    np.testing.assert_array_equal(target.position, moved.position)


def test_aux_button_does_not_engage():
    rt = PoseRetargeter()
    pose = slave_pose()
    target = rt.update(sample(0.001, clutch=False, buttons=BUTTON_AUX), pose)
    assert not target.engaged


def test_gate_rejects_bad_bounds():
    with pytest.raises(ValueError, match="max_position_norm"):
        SampleGate(max_position_norm=0.0)
    with pytest.raises(ValueError, match="rotation_tolerance"):
        SampleGate(rotation_tolerance=math.nan)


# --- JointRetargeter --------------------------------------------------------------------------------

Q_SLAVE = np.array([0.1, 1.2, 1.8, 2.2, -1.57, 0.3])


def test_joint_mode_starts_on_the_measured_joints_not_on_the_touch_angles():
    rt = JointRetargeter()
    q = Q_SLAVE.copy()
    # The study's Fig. 16: the Touch reads joint 2 ≈ 100°, joint 3 ≈ −100° on its first packet.
    first = (0.0, math.radians(100.0), math.radians(-100.0))
    np.testing.assert_array_equal(rt.update(None, q).q, q)
    target = rt.update(sample(0.001, joints=first), q)
    np.testing.assert_array_equal(target.q, q)
    assert target.just_engaged
    # Relative motion from there; the undriven joints hold their engagement values.
    q_moved = q + 0.05  # the measured arm wobbles; the target must not chase it
    target = rt.update(sample(0.002, joints=(0.3, first[1] + 0.02, first[2] - 0.01)), q_moved)
    expected = Q_SLAVE.copy()
    expected[1] += 0.02
    expected[2] -= 0.01
    np.testing.assert_allclose(target.q, expected, atol=1e-15)


def test_joint_mode_signs_and_joint_choice():
    rt = JointRetargeter(master_joints=(2, 0), slave_joints=(3, 0), signs=(-1.0, 1.0))
    rt.update(sample(0.001, joints=(0.1, 0.2, 0.3)), Q_SLAVE)
    target = rt.update(sample(0.002, joints=(0.15, 0.9, 0.4)), Q_SLAVE)
    expected = Q_SLAVE.copy()
    expected[3] -= 0.1
    expected[0] += 0.05
    np.testing.assert_allclose(target.q, expected, atol=1e-15)


def test_joint_mode_clutch_never_steps_and_holds_when_released():
    rt = JointRetargeter()
    q = Q_SLAVE.copy()
    previous = q.copy()
    t = 0.0
    script = (
        [(True, (0.0, 0.01 * k, -0.02 * k)) for k in range(20)]
        + [(False, (0.0, 0.5 + 0.05 * k, 0.5)) for k in range(10)]
        + [(True, (0.0, 1.0 + 0.01 * k, 0.5)) for k in range(20)]
    )
    for clutch, joints in script:
        t += 0.001
        target = rt.update(sample(t, joints=joints, clutch=clutch), q)
        if target.just_engaged or not target.engaged:
            assert np.max(np.abs(target.q - previous)) < 1e-9
        previous = target.q.copy()
        q[:] = target.q  # a perfect follower
    assert rt.counters.engagements == 2
    np.testing.assert_allclose(q[1], Q_SLAVE[1] + 0.19 + 0.19, atol=1e-12)


def test_joint_mode_realigns_onto_the_absolute_mapping_at_a_bounded_rate():
    rate = 0.5  # rad/s
    offsets = (1.0, 2.0)
    rt = JointRetargeter(offsets=offsets, realign_rate=rate)
    theta = np.array([0.0, 0.2, -0.1])
    q = Q_SLAVE.copy()
    target = rt.update(sample(0.0, joints=theta), q)
    np.testing.assert_array_equal(target.q, Q_SLAVE)
    absolute = np.array([theta[1] + offsets[0], theta[2] + offsets[1]])
    residual0 = Q_SLAVE[1:3] - absolute
    dt = 0.01
    previous = target.q.copy()
    for k in range(1, 301):
        target = rt.update(sample(k * dt, joints=theta), q)
        assert np.all(np.abs(target.q - previous) <= rate * dt + 1e-12)
        expected = absolute + np.sign(residual0) * np.maximum(np.abs(residual0) - rate * k * dt, 0.0)
        np.testing.assert_allclose(target.q[1:3], expected, atol=1e-12)
        previous = target.q.copy()
    np.testing.assert_allclose(target.q[1:3], absolute, atol=1e-12)
    np.testing.assert_array_equal(target.q[[0, 3, 4, 5]], Q_SLAVE[[0, 3, 4, 5]])


def test_joint_mode_rejects_bad_samples_and_holds():
    rt = JointRetargeter()
    rt.update(sample(0.001, joints=(0.0, 0.1, 0.1)), Q_SLAVE)
    held = rt.update(sample(0.002, joints=(0.0, 0.2, 0.1)), Q_SLAVE).q.copy()
    cases = [(bad, reason) for bad, reason in bad_samples(0.002) if reason is not Rejection.BAD_ROTATION]
    for k, (bad, reason) in enumerate(cases):
        target = rt.update(bad, Q_SLAVE)
        np.testing.assert_array_equal(target.q, held)
        assert rt.counters.last_rejection is reason
        assert rt.counters.rejected == k + 1


def test_joint_mode_ignores_the_stylus_rotation():
    rt = JointRetargeter()
    rt.update(sample(0.001, joints=(0.0, 0.1, 0.1)), Q_SLAVE)
    target = rt.update(sample(0.002, joints=(0.0, 0.2, 0.1), rotation=1.01 * np.eye(3)), Q_SLAVE)
    assert rt.counters.rejected == 0
    assert target.q[1] == pytest.approx(Q_SLAVE[1] + 0.1, abs=1e-15)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"slave_joints": (1,)}, "slave_joints"),
        ({"master_joints": (1, 3)}, "master_joints"),
        ({"slave_joints": (1, 1)}, "slave_joints"),
        ({"signs": (1.0, 0.5)}, "signs"),
        ({"offsets": (0.0, math.inf)}, "offsets"),
        ({"realign_rate": -1.0}, "realign_rate"),
    ],
)
def test_joint_mode_rejects_bad_configuration(kwargs, field):
    with pytest.raises(ValueError, match=field):
        JointRetargeter(**kwargs)


def test_joint_mode_rejects_malformed_slave_q():
    rt = JointRetargeter()
    with pytest.raises(ValueError, match="slave_q"):
        rt.update(sample(0.001), np.zeros(5))
    with pytest.raises(ValueError, match="slave_q"):
        rt.update(sample(0.001), np.full(6, np.nan))
    assert rt.counters.accepted == 0
