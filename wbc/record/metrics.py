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
the scored free-motion error ‖p_tool(t + s) − p_target(t)‖ smallest. A *press* is measured, whatever
the controller was told: an interval in which the true contact force on the tool exceeds
:data:`CONTACT_THRESHOLD_N`, gaps shorter than :data:`PRESS_GAP_S` bridged. It settles
:data:`SETTLE_S` after its first touch, and the operator holds it while engaged and while the target
moves slower than :data:`HOLD_SPEED` (over ±:data:`HOLD_WINDOW_S`). Over the settled, held part of
every press:
``contact_breaks`` counts the times the tool lost contact, ``contact_force_cv`` and
``master_force_cv`` are the standard deviation over the mean of |F_contact| and of the force the Touch
rendered, and ``impact_ratio`` is the largest |F_contact| of the first :data:`SETTLE_S` of a press over
its held mean (None where no press settled). ``felt_stiffness_n_per_mm`` is, over the presses, the
least slope of the Touch's force against the stylus's travel into the surface (``master_pos`` along
the force) while pressing in: from the touch (the last cycle under a tenth of the held force) until
the force first reaches :data:`HELD_SHARE` of the held mean; a press that is already pressed in when
it touches (the operator pushed while a declared surface slowed the approach) has no press-in.
``force_reflection_rms_error_n`` compares what the Touch renders with the scaled contact force while
in contact. ``payload_estimate_kg`` is the controller's estimate of
a payload nobody declared at the end of the run, and ``payload_settle_s`` the first time after which
it stays within :data:`PAYLOAD_SETTLED` of that value.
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
#: Touches this close together are one press (s).
PRESS_GAP_S = 0.25
#: The press-in ends where the Touch's force first reaches this share of its held mean; the operator holds
#: a press while the target moves slower than this (m/s).
HELD_SHARE = 0.9
HOLD_SPEED = 0.005
#: The target's speed is judged over ±this (s).
HOLD_WINDOW_S = 0.025
#: The payload estimate counts as settled within this of its final value (kg).
PAYLOAD_SETTLED = 0.02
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
    link_delay_s: float = 0.0,
) -> dict[str, float | None]:
    """Flat numbers that say whether the run was good (the module docstring defines the feel ones).

    ``rotation`` maps Touch-frame vectors to the robot base frame, so the force the Touch should
    render for a contact force F (base frame) is ``force_scale · Rᵀ F``. ``link_delay_s`` is the
    link's one-way delay (s, 0 when unknown): what the slave does at t answers what the master did a
    delay before, so the master's force is compared with the slave's signals that much later, and a
    press settles a round trip later than :data:`SETTLE_S` (the operator's force takes that to arrive).
    """
    shift = int(round(link_delay_s / period_s))
    if shift > 0 and "master_force" in signals:
        rendered = signals["master_force"]
        aligned = np.concatenate([np.repeat(rendered[:1], shift, axis=0), rendered[:-shift]])
        signals = {**signals, "master_force": aligned}
    settle_s = SETTLE_S + 2.0 * link_delay_s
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
    reflection_error = np.linalg.norm(signals["master_force"] - expected, axis=1)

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
        **_press_metrics(signals, engaged, in_contact, force_norm, period_s, settle_s),
        **_payload_metrics(signals, t),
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
    signals: dict[str, np.ndarray],
    engaged: np.ndarray,
    in_contact: np.ndarray,
    force: np.ndarray,
    period_s: float,
    settle_s: float,
) -> dict[str, float | int | None]:
    """contact_breaks, contact_force_cv, master_force_cv, impact_ratio and felt_stiffness_n_per_mm over
    every press settled ``settle_s`` after its touch, from the measured contact (module docstring)."""
    gap = int(round(PRESS_GAP_S / period_s))
    pressing = in_contact.copy()
    touching = np.flatnonzero(in_contact)
    for a, b in zip(touching[:-1], touching[1:], strict=True):
        if 1 < b - a <= gap:
            pressing[a:b] = True
    starts = _rising_edges(pressing)
    ends = np.flatnonzero(pressing & ~np.concatenate([pressing[1:], [False]])) + 1
    master = np.linalg.norm(signals["master_force"], axis=1)
    held = (_smoothed_speed(signals["target_pos"], period_s) < HOLD_SPEED) & engaged
    settle = int(round(settle_s / period_s))
    breaks, settled, impacts, stiffness = 0, [], [], []
    for start, end in zip(starts, ends, strict=True):
        if start + settle >= end:
            continue
        window = start + settle + np.flatnonzero(held[start + settle : end])
        if window.size == 0:
            continue
        touches = in_contact[window]
        breaks += int(np.count_nonzero(touches[:-1] & ~touches[1:] & (np.diff(window) == 1)))
        settled.append(window)
        impacts.append(float(force[start : start + settle].max()) / max(float(force[window].mean()), 1e-12))
        slope = _felt_stiffness(signals, master, start, float(master[window].mean()))
        if slope is not None:
            stiffness.append(slope)
    if not settled:
        return {
            "contact_breaks": 0,
            "contact_force_cv": None,
            "master_force_cv": None,
            "impact_ratio": None,
            "felt_stiffness_n_per_mm": None,
        }
    contact = np.concatenate([force[w] for w in settled])
    rendered = np.concatenate([master[w] for w in settled])
    return {
        "contact_breaks": breaks,
        "contact_force_cv": float(contact.std() / max(contact.mean(), 1e-12)),
        "master_force_cv": float(rendered.std() / max(rendered.mean(), 1e-12)),
        "impact_ratio": max(impacts),
        "felt_stiffness_n_per_mm": min(stiffness) if stiffness else None,
    }


def _smoothed_speed(position: np.ndarray, period_s: float) -> np.ndarray:
    """|p(t + w) − p(t − w)| / 2w per cycle, w = HOLD_WINDOW_S (a target that arrives in jittered steps
    still holds still), clipped at the ends."""
    half = max(1, int(round(HOLD_WINDOW_S / period_s)))
    index = np.arange(len(position))
    ahead = position[np.minimum(index + half, len(position) - 1)]
    behind = position[np.maximum(index - half, 0)]
    return np.linalg.norm(ahead - behind, axis=1) / (2 * half * period_s)


def _felt_stiffness(
    signals: dict[str, np.ndarray], master: np.ndarray, start: int, held: float
) -> float | None:
    """The least-squares slope (N/mm) of the Touch's force against the stylus's travel along the force's
    direction, from the press's touch at ``start`` (the last cycle after it under a tenth of the held
    force) until the force first reaches HELD_SHARE of ``held``; None without enough of a press-in or
    without ``master_pos``."""
    if "master_pos" not in signals or held <= 0.0:
        return None
    rising = np.flatnonzero(master[start:] >= HELD_SHARE * held)
    if rising.size == 0:
        return None
    stop = start + int(rising[0]) + 1
    begin = np.flatnonzero(master[start:stop] < 0.1 * held)
    begin = start + int(begin[-1]) if begin.size else start
    if stop - begin < 5:
        return None
    force = signals["master_force"][begin:stop]
    direction = force.sum(axis=0)
    direction /= max(float(np.linalg.norm(direction)), 1e-12)
    travel = -1e3 * signals["master_pos"][begin:stop] @ direction  # mm into the surface
    if np.ptp(travel) < 1e-3:
        return None
    slope, _ = np.polyfit(travel, master[begin:stop], 1)
    return float(slope)


def _payload_metrics(signals: dict[str, np.ndarray], t: np.ndarray) -> dict[str, float | None]:
    """payload_estimate_kg (the final estimate) and payload_settle_s (module docstring)."""
    if "payload_est" not in signals or not len(t):
        return {"payload_estimate_kg": None, "payload_settle_s": None}
    mass = signals["payload_est"][:, 0]
    final = float(mass[-1])
    outside = np.flatnonzero(np.abs(mass - final) > PAYLOAD_SETTLED)
    settle = float(t[outside[-1] + 1] - t[0]) if outside.size else 0.0
    return {"payload_estimate_kg": final, "payload_settle_s": settle}


def loop_statistics(work: np.ndarray, period: float) -> dict[str, float | int]:
    """The slave loop iteration's work (the controller, its link end, the physics, the recording; µs):
    median, p99, max, and how many iterations overran by more than a whole period (stalls of the
    process, not slow cycles)."""
    return {
        "loop_median_us": float(np.median(work)),
        "loop_p99_us": float(np.percentile(work, 99)),
        "loop_max_us": float(work.max()),
        "loop_stalls": int(np.count_nonzero(work > 2e6 * period)),
    }


def link_statistics(receive_us: np.ndarray) -> dict[str, float]:
    """The slave loop's receive slice (the link's poll, µs, every recorded cycle): median, p99 and max
    (NaN for a run that recorded no cycle)."""
    if not len(receive_us):
        return dict.fromkeys(("link_median_us", "link_p99_us", "link_max_us"), float("nan"))
    return {
        "link_median_us": float(np.median(receive_us)),
        "link_p99_us": float(np.percentile(receive_us, 99)),
        "link_max_us": float(receive_us.max()),
    }
