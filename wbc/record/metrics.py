"""The run's metrics (``metrics.json``), computed from the recorded signals.

Signals (each ``(n_cycles, k)``): ``t``; measured ``q``, ``dq``; references ``q_ref``, ``dq_ref``,
``ddq_ref``; commanded ``tau``; the retarget ``target_pos``/``target_rot`` and the measured tool
``ee_pos``/``ee_rot`` (rotations row-major 3×3); ``engaged``; the true tool ``contact_force`` (base
frame); ``master_command`` (the force the slave commands to the Touch) and ``master_force`` (what
the Touch renders after its passivity layer), both Touch frame; ``obstacle_distance`` and
``self_distance`` (m); ``cycle_us`` (``cycle_overruns`` counts control cycles longer than the period);
``ddq_limit``, the accelerations the modules' torque allowed the reference each cycle, and
``press_force``, the normal force a press commanded, and ``governed``, set while the approach to a
contact obstacle was slowed (all optional: older logs lack them; free motion excludes the governed
approach and the press).

Feel. ``tracking_delay_ms`` is the shift s (ms) of the tool's trace against the target's that makes
the scored free-motion error ‖p_tool(t + s) − p_target(t)‖ smallest. A *press* is an interval in which
a press force is commanded (or, without ``press_force``, in which the tool touches, gaps shorter than
:data:`PRESS_GAP_S` bridged); it is *held* while that force is at least :data:`HELD_SHARE` of its
largest, it settles :data:`SETTLE_S` after its first touch, and the operator holds it still while the
target moves slower than :data:`HOLD_SPEED`. Over the settled, held, still part of every press:
``contact_breaks`` counts the times the tool lost contact, ``contact_force_cv`` and
``master_force_cv`` are the standard deviation over the mean of |F_contact| and of the force the Touch
rendered, and ``impact_ratio`` is the largest |F_contact| of the first :data:`SETTLE_S` of a press over
its settled mean (None where no press settled).
"""

from __future__ import annotations

import numpy as np

from robots.limits import JointLimits

#: Tracking is scored this long after each engagement, once the transient has passed.
SETTLE_S = 0.5
#: The tool is "in contact" while the true contact force exceeds this. Free motion excludes contact
#: and the ``CONTACT_RELEASE_S`` after it: a position-controlled slave pressing on an obstacle has its
#: reference inside it (that penetration is what makes the force), and lifting off, the tool trails
#: the target by that penetration until the reference is out again.
CONTACT_THRESHOLD_N = 0.5
CONTACT_RELEASE_S = 1.0
#: Touches this close together are one press when no press force is recorded (s).
PRESS_GAP_S = 0.25
#: A press is held while its commanded force is at least this share of its largest, and the operator
#: holds it while the target moves slower than this (m/s).
HELD_SHARE = 0.9
HOLD_SPEED = 0.005
#: The longest tool-versus-target shift ``tracking_delay_ms`` considers (s).
MAX_DELAY_S = 0.25


def _rotation_angles_deg(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Angle of R_aᵀ R_b for each row pair (rows are row-major 3×3 matrices)."""
    a = r_a.reshape(-1, 3, 3)
    b = r_b.reshape(-1, 3, 3)
    trace = np.einsum("nij,nij->n", a, b)  # tr(Aᵀ B)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def _rising_edges(flag: np.ndarray) -> np.ndarray:
    previous = np.concatenate([[False], flag[:-1]])
    return np.flatnonzero(flag & ~previous)


def _since_last_edge(t: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """For each cycle, the time since the most recent rising edge (inf before the first)."""
    since = np.full(t.shape, np.inf)
    for k, start in enumerate(edges):
        stop = edges[k + 1] if k + 1 < len(edges) else len(t)
        since[start:stop] = t[start:stop] - t[start]
    return since


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else 0.0


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else 0.0


def _min_mm(x: np.ndarray) -> float | None:
    """Smallest finite value in mm, or None when nothing was measured (e.g. no keep-out obstacle)."""
    finite = x[np.isfinite(x)]
    return 1e3 * float(finite.min()) if finite.size else None


def compute_metrics(
    signals: dict[str, np.ndarray],
    limits: JointLimits,
    force_scale: float,
    rotation: np.ndarray,
    period_s: float,
    max_master_force: float,
) -> dict[str, float | None]:
    """Flat numbers that say whether the run was good (the module docstring defines the feel ones).

    ``rotation`` maps Touch-frame vectors to the robot base frame, so the force the Touch should
    render for a contact force F (base frame) is ``force_scale · Rᵀ F``.
    """
    t = signals["t"][:, 0]
    engaged = signals["engaged"][:, 0] > 0.5
    force = signals["contact_force"]
    force_norm = np.linalg.norm(force, axis=1)
    in_contact = force_norm > CONTACT_THRESHOLD_N
    contact_ends = np.flatnonzero(in_contact[:-1] & ~in_contact[1:]) + 1
    since_contact = _since_last_edge(t, contact_ends)  # time since a contact ended (inf before any)
    since_contact[in_contact] = 0.0
    free = ~in_contact & (since_contact > CONTACT_RELEASE_S)
    if "governed" in signals:  # the approach to a contact obstacle is slowed there on purpose
        free &= signals["governed"][:, 0] < 0.5
    if "press_force" in signals:  # a press holds the tool on the surface, short of the target
        free &= signals["press_force"][:, 0] <= 0.0

    since_engaged = _since_last_edge(t, _rising_edges(engaged))
    scored = engaged & (since_engaged >= SETTLE_S)
    position_error_mm = 1e3 * np.linalg.norm(signals["ee_pos"] - signals["target_pos"], axis=1)
    orientation_error = _rotation_angles_deg(signals["ee_rot"], signals["target_rot"])

    edges = _rising_edges(engaged)
    jump_at = np.union1d(edges, [0]) if len(t) else np.array([], int)
    target_step_mm = 1e3 * np.linalg.norm(
        np.diff(signals["target_pos"], axis=0, prepend=signals["ee_pos"][:1]), axis=1
    )

    expected = force_scale * force @ rotation  # rows: (Rᵀ F)ᵀ = Fᵀ R
    reflectable = in_contact & (np.linalg.norm(expected, axis=1) < max_master_force)
    reflection_error = np.linalg.norm(signals["master_command"] - expected, axis=1)

    q = signals["q"]
    outside = (q < limits.position_lower) | (q > limits.position_upper)
    cycle = signals["cycle_us"][:, 0]
    if "ddq_limit" in signals:
        accel_ratio = np.abs(signals["ddq_ref"]) / np.maximum(signals["ddq_limit"], 1e-12)
    else:
        accel_ratio = np.abs(signals["ddq_ref"]) / limits.acceleration
    return {
        "duration_s": float(t[-1] - t[0] + period_s) if len(t) else 0.0,
        "cycles": int(len(t)),
        "position_rms_mm": _rms(position_error_mm[scored & free]),
        "position_max_mm": _max(position_error_mm[scored & free]),
        "position_rms_in_contact_mm": _rms(position_error_mm[scored & in_contact]),
        "orientation_rms_deg": _rms(orientation_error[scored & free]),
        "tracking_delay_ms": _tracking_delay_ms(signals, scored & free, period_s),
        "max_joint_speed_ratio": _max(np.abs(signals["dq"]) / limits.velocity),
        "max_joint_accel_ratio": _max(accel_ratio),
        "max_torque_ratio": _max(np.abs(signals["tau"]) / limits.effort),
        "joint_limit_violations": int(np.count_nonzero(outside.any(axis=1))),
        "min_obstacle_distance_mm": _min_mm(signals["obstacle_distance"]),
        "min_self_distance_mm": _min_mm(signals["self_distance"]),
        "max_contact_force_n": _max(force_norm),
        "max_master_force_n": _max(np.linalg.norm(signals["master_force"], axis=1)),
        "force_reflection_rms_error_n": _rms(reflection_error[reflectable]),
        "contact_time_s": float(np.count_nonzero(in_contact) * period_s),
        **_press_metrics(signals, t, in_contact, force_norm, period_s),
        "max_engage_jump_mm": _max(target_step_mm[jump_at]),
        "engagements": int(len(edges)),
        "cycle_median_us": float(np.median(cycle)) if cycle.size else 0.0,
        "cycle_p99_us": float(np.percentile(cycle, 99)) if cycle.size else 0.0,
        "cycle_max_us": _max(cycle),
        "cycle_overruns": int(np.count_nonzero(cycle > 1e6 * period_s)),
    }


def _tracking_delay_ms(signals: dict[str, np.ndarray], scored: np.ndarray, period_s: float) -> float | None:
    """The shift (ms, a whole number of cycles up to MAX_DELAY_S) of the tool's trace that best lays it on
    the target's over the ``scored`` cycles (module docstring); None with nothing scored."""
    index = np.flatnonzero(scored)
    if index.size == 0:
        return None
    tool, target = signals["ee_pos"], signals["target_pos"]
    best, best_shift = np.inf, 0
    for shift in range(int(round(MAX_DELAY_S / period_s)) + 1):
        kept = index[index + shift < len(tool)]
        if kept.size < index.size // 2:
            break
        error = float(np.mean(np.sum((tool[kept + shift] - target[kept]) ** 2, axis=1)))
        if error < best:
            best, best_shift = error, shift
    return 1e3 * best_shift * period_s


def _press_metrics(
    signals: dict[str, np.ndarray], t: np.ndarray, in_contact: np.ndarray, force: np.ndarray, period_s: float
) -> dict[str, float | int | None]:
    """contact_breaks, contact_force_cv, master_force_cv and impact_ratio over every settled press."""
    commanded = signals["press_force"][:, 0] if "press_force" in signals else None
    if commanded is not None:
        pressing = commanded > 0.0
    else:
        gap = int(round(PRESS_GAP_S / period_s))
        pressing = in_contact.copy()
        touching = np.flatnonzero(in_contact)
        for a, b in zip(touching[:-1], touching[1:], strict=True):
            if 1 < b - a <= gap:
                pressing[a:b] = True
    starts = _rising_edges(pressing)
    ends = np.flatnonzero(pressing & ~np.concatenate([pressing[1:], [False]])) + 1
    master = np.linalg.norm(signals["master_force"], axis=1)
    target_speed = np.linalg.norm(np.gradient(signals["target_pos"], period_s, axis=0), axis=1)
    still = target_speed < HOLD_SPEED
    settle = int(round(SETTLE_S / period_s))
    breaks, settled, impacts = 0, [], []
    for start, end in zip(starts, ends, strict=True):
        touches = np.flatnonzero(in_contact[start:end])
        if touches.size == 0:
            continue
        first = start + int(touches[0])
        if commanded is not None:  # the hold ends where the commanded force starts to fall
            held = np.flatnonzero(commanded[start:end] >= HELD_SHARE * commanded[start:end].max())
            end = start + int(held[-1]) + 1
        if first + settle >= end:
            continue
        window = first + settle + np.flatnonzero(still[first + settle : end])
        if window.size == 0:
            continue
        touching = in_contact[window]
        breaks += int(np.count_nonzero(touching[:-1] & ~touching[1:] & (np.diff(window) == 1)))
        settled.append(window)
        impacts.append(float(force[first : first + settle].max()) / max(float(force[window].mean()), 1e-12))
    if not settled:
        return {"contact_breaks": 0, "contact_force_cv": None, "master_force_cv": None, "impact_ratio": None}
    contact = np.concatenate([force[w] for w in settled])
    rendered = np.concatenate([master[w] for w in settled])
    return {
        "contact_breaks": breaks,
        "contact_force_cv": float(contact.std() / max(contact.mean(), 1e-12)),
        "master_force_cv": float(rendered.std() / max(rendered.mean(), 1e-12)),
        "impact_ratio": max(impacts),
    }
