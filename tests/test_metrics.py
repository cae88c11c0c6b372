"""metrics.json from hand-made signals whose every number is known in advance."""

from __future__ import annotations

import numpy as np
import pytest

from robots.a2085 import joint_limits
from wbc.record.metrics import compute_metrics

DT = 1e-3
N = 4000  # 4 s


def _signals() -> dict[str, np.ndarray]:
    t = np.arange(N) * DT
    s = {
        "t": t[:, None],
        "q": np.zeros((N, 6)),
        "dq": np.zeros((N, 6)),
        "ddq_ref": np.zeros((N, 6)),
        "tau": np.zeros((N, 6)),
        "target_pos": np.zeros((N, 3)),
        "target_rot": np.tile(np.eye(3).ravel(), (N, 1)),
        "ee_pos": np.zeros((N, 3)),
        "ee_rot": np.tile(np.eye(3).ravel(), (N, 1)),
        "engaged": np.zeros((N, 1)),
        "contact_force": np.zeros((N, 3)),
        "master_command": np.zeros((N, 3)),
        "master_force": np.zeros((N, 3)),
        "obstacle_distance": np.full((N, 1), np.nan),
        "self_distance": np.full((N, 1), 0.05),
        "cycle_us": np.full((N, 1), 100.0),
    }
    s["engaged"][1000:] = 1.0  # engaged at 1.0 s
    s["ee_pos"][:, 0] = 0.002  # a constant 2 mm tracking error
    s["contact_force"][2500:2800, 2] = -10.0  # pressing down 2.5–2.8 s
    s["ee_pos"][2500:3000, 0] = 0.050  # 50 mm "error" while pressing and just after
    return s


def test_tracking_is_scored_in_free_motion_after_the_settling_time():
    rotation = np.array([[0, 0, -1], [-1, 0, 0], [0, 1, 0]], float)
    s = _signals()
    s["master_command"][:] = 0.1 * s["contact_force"] @ rotation  # perfect reflection
    m = compute_metrics(s, joint_limits(), 0.1, rotation, DT, 3.3)
    # Scored: engaged and ≥ 0.5 s after engagement (t ≥ 1.5 s), not in contact, not within 1 s after it.
    assert m["position_rms_mm"] == pytest.approx(2.0)
    assert m["position_max_mm"] == pytest.approx(2.0)
    assert m["position_rms_in_contact_mm"] == pytest.approx(50.0)
    assert m["contact_time_s"] == pytest.approx(0.3)
    assert m["max_contact_force_n"] == pytest.approx(10.0)
    assert m["force_reflection_rms_error_n"] == pytest.approx(0.0, abs=1e-12)
    assert m["engagements"] == 1
    assert m["max_engage_jump_mm"] == pytest.approx(2.0)  # start-up: target 2 mm from the measured tool
    assert m["min_obstacle_distance_mm"] is None and m["min_self_distance_mm"] == pytest.approx(50.0)
    assert m["cycle_median_us"] == 100.0 and m["joint_limit_violations"] == 0
    assert m["cycle_overruns"] == 0
    s["cycle_us"][[10, 20, 30], 0] = (999.0, 1000.5, 2500.0)  # two control cycles longer than the 1 ms period
    assert compute_metrics(s, joint_limits(), 0.1, rotation, DT, 3.3)["cycle_overruns"] == 2


def test_limit_ratios_and_violations():
    limits = joint_limits()
    s = _signals()
    s["dq"][100, 1] = 0.5 * limits.velocity[1]
    s["ddq_ref"][200, 3] = -2.0 * limits.acceleration[3]
    s["tau"][300, 0] = 0.25 * limits.effort[0]
    s["q"][400:410, 5] = limits.position_upper[5] + 0.01
    s["master_command"][2600] = (0.5, 0.0, 0.0)  # a 0.5 N reflection error while in contact
    m = compute_metrics(s, limits, 0.1, np.eye(3), DT, 3.3)
    assert m["max_joint_speed_ratio"] == pytest.approx(0.5)
    assert m["max_joint_accel_ratio"] == pytest.approx(2.0)
    assert m["max_torque_ratio"] == pytest.approx(0.25)
    assert m["joint_limit_violations"] == 10
    # Nothing commanded while 0.1 × 10 N is expected: 1 N off in every contact cycle, √1.25 N in one.
    assert m["force_reflection_rms_error_n"] == pytest.approx(np.sqrt((299 * 1.0 + 1.25) / 300), rel=1e-9)
