"""Slave contact wrench → force on the Touch: rotate, scale, gate, saturate, rate-limit.

Per cycle, with f_r the force the environment exerts on the tool (robot base frame):

    f_r ← 0                                            while the tool touches nothing (no buzz in free motion)
    f_r ← γ (I − n nᵀ) f_r                             on a surface of normal n: its sideways part × γ (the
                                                       master renders the normal part, its local surface)
    f_d = g · k · R_rmᵀ · f_r                          rotate into the Touch frame, scale, gate
    f_d ← LP(f_d)                                       critically damped low-pass, bandwidth B
    f_d ← f_d · min(1, F_peak / |f_d|)                 peak 3.3 N, direction kept
    f   = f_prev + clip_norm(f_d − f_prev, ρ · Δt)      rate limit ρ (N/s)

Along a surface's normal the operator feels the master's own surface model (:mod:`retarget.
local_surface`), rendered on the master's side of the link at its servo rate: as stiff as the device
allows, and with no delay in its loop through the operator's hand. What crosses the link is the
rest, the friction a sliding tool feels. The motors' thermal budget is the master's too
(:mod:`retarget.thermal`): it holds for everything rendered.

Scale. k defaults to :data:`DEFAULT_FORCE_SCALE` = 0.1 master N per slave N. The operator presses
the slave's surface with their force on the master's surface over k (:mod:`wbc.control.
contact_guard`): a 1 N push on the Touch presses with 10 N, and the 0.88 N the Touch holds
continuously with 8.8 N, in the range a 15 mm tool on this arm presses with. A session's scale never exceeds
:data:`MAX_FORCE_SCALE` = 1, the arm's own force: the configured scale and the operator's requests
while running are bounded by it on both ends of the link (the renderer itself takes any positive k,
so that tests can drive it into saturation). Torques in the wrench are dropped: the Touch renders
force only.

Loop gain. The force moves the operator's hand, which moves the slave: where the slave meets a
stiffness K, a loop closes with gain K · k · s / k_h (s the position scale, k_h the hand's stiffness,
≈ 300 N/m), and delay in it makes any gain above one oscillate. Along a surface's normal no such
loop crosses the link (the master's surface closes it locally); sideways, a tool held by friction
meets the servo's own stiffness (≈ 1500 N/m here, a gain of 1.25 with the default scales, and more
where the tool sticks and slips), so the sideways force is scaled by γ (``tangential_scale``): small
enough that the loop's gain stays well under one at any delay, since a tool stuck by friction over
a slow link is where that loop meets its delay. The low-pass LP takes the force's content
above B (``bandwidth``, Hz; infinite: none) — the hand–stylus resonance near 13 Hz and the contact's
own ripple — out of the loop; it is two first-order stages y ← y + a (u − y), a = 1 − exp(−2π B Δt),
a delay of ≈ 1/(π B) at low frequency.

Gate g. BUTTON_AUX (stylus button 2) toggles force feedback on and off; g ramps between 0 and 1
over ``ramp_time`` instead of stepping, and starts at 0 so forces rise gently when the renderer is
created (CHAI3D ramps forces in over 2 s). Non-finite input drops the force to zero at once (safe
output, counted) — the one place a step is allowed.

Changing k or g while running (:meth:`ForceRenderer.set_force_scale`,
:meth:`ForceRenderer.set_force_feedback`, e.g. from the operator's keys over the link): k moves
linearly to its new value over ``ramp_time``, g ramps as above, so neither steps the force.

The rate limit keeps steps ≤ ρ·Δt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from retarget.alignment import FrameAlignment
from robots.interfaces import BUTTON_AUX
from robots.numerics import mat3
from robots.touch import MAX_FORCE, TouchModel

#: Master N per slave N (module docstring, "Scale").
DEFAULT_FORCE_SCALE = 0.1
#: The largest force scale a session may use (master N per slave N): above 1 the Touch would render
#: more force than the arm meets. Bounds the settings and the operator's requests (module docstring).
MAX_FORCE_SCALE = 1.0
#: Largest change of the rendered force per second (N/s): 3.3 N in 66 ms, no force impulses.
RATE_LIMIT = 50.0
#: Seconds for the force-feedback gate to go fully on or off.
RAMP_TIME = 1.0
#: Bandwidth of the force's low-pass (Hz), and the share of a press's sideways force reflected
#: (the module docstring's "Loop gain").
BANDWIDTH = 15.0
TANGENTIAL_SCALE = 0.2


@dataclass
class ForceCounters:
    """Cycles in which each limit acted, inputs refused, and feedback toggles."""

    non_finite: int = 0
    saturated: int = 0  # desired force cut by the peak limit
    rate_limited: int = 0
    toggles: int = 0


class ForceRenderer:
    """The force the Touch renders, from the slave's contact wrench (see module doc).

    ``alignment`` gives R_rm; ``peak_force`` defaults to the Touch's 3.3 N; ``touch`` is the kinematic
    model whose position Jacobian :meth:`joint_torques` uses.
    """

    def __init__(
        self,
        alignment: FrameAlignment | None = None,
        force_scale: float = DEFAULT_FORCE_SCALE,
        peak_force: float = MAX_FORCE,
        rate_limit: float = RATE_LIMIT,
        ramp_time: float = RAMP_TIME,
        enabled: bool = True,
        touch: TouchModel | None = None,
        bandwidth: float = BANDWIDTH,
        tangential_scale: float = TANGENTIAL_SCALE,
    ) -> None:
        self.alignment = alignment if alignment is not None else FrameAlignment()
        for name, value in (
            ("force_scale", force_scale),
            ("peak_force", peak_force),
            ("rate_limit", rate_limit),
            ("ramp_time", ramp_time),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"ForceRenderer.{name} must be finite and > 0, got {value}")
        if not bandwidth > 0.0:
            raise ValueError(f"ForceRenderer.bandwidth must be > 0 Hz (inf: no low-pass), got {bandwidth}")
        self.force_scale = float(force_scale)
        self._scale_goal = self.force_scale
        self._scale_rate = 0.0  # |Δk| per second while ramping to _scale_goal
        self.peak_force = float(peak_force)
        self.rate_limit = float(rate_limit)
        self.ramp_time = float(ramp_time)
        if not 0.0 <= tangential_scale <= 1.0:
            raise ValueError(f"ForceRenderer.tangential_scale must be in [0, 1], got {tangential_scale}")
        self.bandwidth = float(bandwidth)
        self.tangential_scale = float(tangential_scale)
        self._low_pass = [0.0] * 6  # the two stages' x, y, z
        self.enabled = enabled
        self.counters = ForceCounters()
        self.force = np.zeros(3)
        self.gain = 0.0
        self.touch = touch if touch is not None else TouchModel()
        self._jacobian = np.zeros((3, 3))
        self._rotation_t = mat3.transpose(self.alignment.rotation_entries)  # R_rmᵀ
        self._torques = np.zeros(3)
        self._aux_held = False

    @property
    def force_scale_goal(self) -> float:
        """The force scale k is ramping to (equal to :attr:`force_scale` when not ramping)."""
        return self._scale_goal

    def set_force_scale(self, scale: float) -> None:
        """Make k go to ``scale`` (finite, > 0), linearly over ``ramp_time``."""
        if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"ForceRenderer.force_scale must be finite and > 0, got {scale!r}")
        self._scale_goal = float(scale)
        self._scale_rate = abs(self._scale_goal - self.force_scale) / self.ramp_time

    def set_force_feedback(self, enabled: bool) -> None:
        """Force feedback on or off; the gate g ramps there over ``ramp_time``."""
        if enabled != self.enabled:
            self.enabled = bool(enabled)
            self.counters.toggles += 1

    def reset(self) -> None:
        """Zero force, gate closed (it ramps in again if enabled)."""
        self.force[:] = 0.0
        self.gain = 0.0
        self._low_pass = [0.0] * 6
        self._aux_held = False

    def update(
        self,
        wrench_or_force: np.ndarray,
        dt: float,
        buttons: int | None = None,
        normal: np.ndarray | None = None,
        touching: bool = True,
    ) -> np.ndarray:
        """Refill and return :attr:`force` (N, Touch frame) for the contact force or wrench ``[f; m]``
        (robot base frame, the environment's force on the tool) over a cycle of ``dt`` seconds.
        ``buttons`` is the stylus button mask this cycle (None: unknown, no toggle); ``normal`` the unit
        normal of the surface the tool is on (robot base frame; None: none), whose normal force the
        master renders and whose sideways force is scaled by γ; ``touching`` false renders nothing."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"ForceRenderer.update: dt must be finite and > 0, got {dt}")
        if buttons is not None:
            self._handle_buttons(buttons)
        goal = 1.0 if self.enabled else 0.0
        ramp = dt / self.ramp_time
        self.gain = min(goal, self.gain + ramp) if goal > self.gain else max(goal, self.gain - ramp)
        if self.force_scale != self._scale_goal:
            step, to_go = self._scale_rate * dt, self._scale_goal - self.force_scale
            if abs(to_go) <= step:
                self.force_scale = self._scale_goal
            else:
                self.force_scale += math.copysign(step, to_go)
        force = self.force
        contact = wrench_or_force.tolist()[:3]
        if not all(map(math.isfinite, contact)):
            self.counters.non_finite += 1
            force[:] = 0.0
            return force

        if not touching:
            contact = [0.0, 0.0, 0.0]
        elif normal is not None:
            nx, ny, nz = normal.tolist()
            along = contact[0] * nx + contact[1] * ny + contact[2] * nz
            contact = [
                self.tangential_scale * (c - along * n) for c, n in zip(contact, (nx, ny, nz), strict=True)
            ]
        dx, dy, dz = mat3.matvec(self._rotation_t, contact)
        gain = self.gain * self.force_scale
        dx, dy, dz = _low_pass(
            self._low_pass, -math.expm1(-2.0 * math.pi * self.bandwidth * dt), dx * gain, dy * gain, dz * gain
        )
        limit = self.peak_force
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        if norm > limit:
            shrink = limit / norm
            dx, dy, dz = dx * shrink, dy * shrink, dz * shrink
            self.counters.saturated += 1

        fx, fy, fz = force.tolist()
        sx, sy, sz = dx - fx, dy - fy, dz - fz
        max_step = self.rate_limit * dt
        step_norm = math.sqrt(sx * sx + sy * sy + sz * sz)
        if step_norm > max_step:
            shrink = max_step / step_norm
            sx, sy, sz = sx * shrink, sy * shrink, sz * shrink
            self.counters.rate_limited += 1
        force[0], force[1], force[2] = fx + sx, fy + sy, fz + sz
        return force

    def joint_torques(self, joint_angles: np.ndarray) -> np.ndarray:
        """τ = J(θ)ᵀ · f: the Touch joint torques (N·m, θ1..θ3) that render the current :attr:`force`
        at the gimbal centre (J = ∂p/∂θ, the Touch model's position Jacobian). Returns a buffer
        refilled on each call."""
        self.touch.position_jacobian(joint_angles, out=self._jacobian)
        np.matmul(self._jacobian.T, self.force, out=self._torques)
        return self._torques

    def _handle_buttons(self, buttons: int) -> None:
        held = bool(buttons & BUTTON_AUX)
        if held and not self._aux_held:
            self.enabled = not self.enabled
            self.counters.toggles += 1
        self._aux_held = held


def _low_pass(state: list[float], a: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Two first-order stages on (x, y, z), ``state`` = the stages' values, updated in place."""
    for i, u in enumerate((x, y, z)):
        state[i] += a * (u - state[i])
        state[3 + i] += a * (state[i] - state[3 + i])
    return state[3], state[4], state[5]
