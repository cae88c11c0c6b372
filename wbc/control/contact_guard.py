"""How the tool meets what it touches: a slowed approach where a surface is declared, and a press of
bounded force, normal to the surface the arm has measured.

The slave is position-controlled, and a position-controlled press goes wrong on a stiff surface: the
joints' stiffness turns a reference pushed into the surface into a wrench that also pushes sideways,
and the stick-slip chatters; a surface that is not where the model says either comes early (the
reference dives into it at the operator's speed) or late (the tool stops short). So the press
never relies on a model of the surface. With the plane the tool has *measured* (:class:`~wbc.control.
touch.TouchedSurface`: through the measured tool point p, normal n), and the height h(x) = n·(x − p):

- **Normal press.** While the operator's goal is inside the plane, its normal component is replaced:
  by the measured tool's while the tool touches, so that the reference holds the tool where it touches
  and the joints' stiffness pushes neither into the surface nor away from it; by the plane's, where
  it was last touched, while it does not (a tool that bounced off comes back, at the touch speed).
  Tangentially the tool goes where the operator takes it. The press is a wrench of the torque layer's,
  τ_press = Jᵀ(q) [−F n; 0], with the force the operator presses with through the master's local
  surface (:mod:`retarget.local_surface`), over the force scale k:

      F = min(f_operator / k, F_max)   (+ a preload F₀ while the goal is inside; rising at most ρ per second,
                                        falling at most 4ρ)

  so the contact is as stiff as the surface is, the force is bounded however far the operator pushes,
  and the loop through the operator's hand runs through the master's own surface model, with no delay
  in it. The press acts only on a tool at the plane: in full from the plane to ``give`` inside it, faded
  to nothing :data:`TOUCHING` outside it and ``give`` further in (pushing a tool that is not on the
  surface would fling it: at the approach into the surface, through a surface that gives way).
- **Release.** The operator lifts the goal out of the plane, the master's surface force falls, F falls
  with it, the reference follows the goal. A plane the tool no longer touches is forgotten once the
  goal is out of it, or after :data:`SURFACE_GRACE_S` if the goal stays in (the surface is gone).
- **Governed approach** (declared contact obstacles only, optional). Where a surface is declared, the
  IK's step toward it is held to v(d) Δt with

      v(d) = v_touch + κ · max(d − d_tol, 0)

  d the declared gap: the tool slows exponentially with time constant 1/κ and touches at v_touch,
  whatever speed the operator came in with, anywhere within the model's tolerance d_tol of the
  declared surface — in front of it or behind it, where the approach goes on at v_touch until the
  tool measures the touch. There the aim stays within :data:`GOVERN_LEAD` of the measured tool along
  the normal, so that a tool stopped by the surface is pushed with no more than the joints' stiffness
  over that lead (≈ 1.5 N) while its touch is measured — enough to be seen where a touch is expected
  (:class:`~wbc.control.touch.ContactDetector`, ``expecting``), too little to push it sideways. A
  declared surface never stops the tool and never presses it; without one the tool arrives at the
  operator's speed, and what it touches is still measured and pressed. While
  the approach is slowed the operator feels it: the master renders the plane through the tool with
  the declared normal (:attr:`ContactGuard.plane`), a surface that gives way at the tool's own speed,
  so the stylus does not run ahead of the tool; the touched plane takes its place where the tool
  touches.

:attr:`ContactGuard.pressing` says whether a press force acts, so that the torque layer's integrator
stands still while a contact holds the tool back.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from retarget.conditioning import ConditionedTarget
from robots.obstacles import Obstacle
from wbc.control.touch import TouchedSurface

#: Speed at which the tool touches a declared contact obstacle (m/s).
TOUCH_SPEED = 0.01
#: Rate of the approach's slow-down (1/s): the allowed approach speed grows by this per metre of gap.
APPROACH_RATE = 5.0
#: How far a declared surface may be from where it is (m): the approach is at touch speed that close.
MODEL_TOLERANCE = 0.006
#: Largest press force (N), and the preload that keeps the tool on a surface the operator presses on.
MAX_FORCE = 20.0
PRELOAD = 1.5
#: Fastest rise of the press force (N/s); it falls up to four times as fast.
FORCE_RATE = 120.0
#: The tool counts as on the plane this close outside it (m).
TOUCHING = 0.2e-3
#: Penetration past the plane beyond which the press fades out, should the surface give way (m).
GIVE = 0.005
#: A plane not touched for this long, with the goal still in it, is gone (s).
SURFACE_GRACE_S = 0.3
#: A slowed approach's plane stays on the master this long after the approach last bound (s).
GOVERNED_HOLD_S = 0.05
#: How far the slowed approach's aim may lead the measured tool into a declared surface (m).
GOVERN_LEAD = 0.002


class ContactGuard:
    """The rules of the module docstring. ``obstacles``: the declared ones (only those with ``contact``
    set slow the approach; the IK's collision constraints keep every link out of the others);
    ``tool_radius`` (m) and ``dt`` (s)."""

    def __init__(
        self,
        obstacles: Sequence[Obstacle],
        tool_radius: float,
        dt: float,
        touch_speed: float = TOUCH_SPEED,
        approach_rate: float = APPROACH_RATE,
        model_tolerance: float = MODEL_TOLERANCE,
        max_force: float = MAX_FORCE,
        preload: float = PRELOAD,
        force_rate: float = FORCE_RATE,
        give: float = GIVE,
    ) -> None:
        self.obstacles = tuple(o for o in obstacles if o.contact)
        self.tool_radius = tool_radius
        self.dt = dt
        self.touch_speed = touch_speed
        self.approach_rate = approach_rate
        self.model_tolerance = model_tolerance
        self.max_force = max_force
        self.preload = preload
        self.rise = force_rate * dt
        self.fall = 4.0 * force_rate * dt
        self.give = give
        self.surface = TouchedSurface(dt)
        #: The press force (N) along the surface's normal.
        self.force = 0.0
        self.pressing = False
        self.governed = False
        self.wrench = np.zeros(6)
        self._untouched = 0.0
        self._governed_normal = np.zeros(3)
        self._governed_point = np.zeros(3)
        self._governed_for = 0.0  # how much longer the slowed approach's plane stays (s)

    def reset(self) -> None:
        """No surface, no press."""
        self.surface.reset()
        self.force = 0.0
        self.pressing = False
        self.governed = False
        self._untouched = 0.0
        self._governed_for = 0.0

    @property
    def expecting(self) -> bool:
        """A declared surface slows the approach (or did a moment ago): a touch is expected."""
        return self._governed_for > 0.0

    def plane(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The plane the master renders (module docstring): the touched surface's (point, normal) while
        there is one, else a slowed approach's (through the measured tool, the declared normal), else
        None. Base frame."""
        if self.surface.active:
            return self.surface.point, self.surface.normal
        if self._governed_for > 0.0:
            return self._governed_point, self._governed_normal
        return None

    def press(
        self,
        goal: ConditionedTarget,
        tool_position: np.ndarray,
        tool_velocity: np.ndarray,
        touching: bool,
        contact_force: np.ndarray,
        operator_force: float,
    ) -> None:
        """One engaged cycle: learn the plane from a touch (``touching``, the measured ``contact_force`` on
        the tool, its measured position and velocity), hold the ``goal`` (in place) at the tool's height
        while it is inside the plane, and move the press force toward ``operator_force`` (N, the master's
        surface force over the force scale)."""
        surface = self.surface
        surface.observe(tool_velocity)
        if touching:
            declared = self._governed_normal if self._governed_for > 0.0 else None
            surface.touch(contact_force, tool_position, tool_velocity, declared, goal.velocity)
            self._untouched = 0.0
        target = 0.0
        if surface.active:
            tool_height = surface.height(tool_position)
            hold = tool_height if touching else max(0.0, tool_height - self.touch_speed * self.dt)
            inside = surface.height(goal.position) - hold
            if inside < 0.0:
                normal = surface.normal
                goal.position -= normal * inside
                goal.velocity -= normal * min(float(normal @ goal.velocity), 0.0)
                if touching:
                    target = min(max(operator_force, self.preload), self.max_force)
            if not touching:
                self._untouched += self.dt
                if inside >= 0.0 or self._untouched > SURFACE_GRACE_S:
                    surface.reset()
        self._ramp(target)

    def relax(self) -> None:
        """No operator presses (the clutch is released, the master silent): the press force ramps down,
        the plane kept, so the tool is let go of as gently as it was pressed."""
        self._ramp(0.0)
        self.governed = False
        self._governed_for = 0.0

    def _ramp(self, target: float) -> None:
        force = self.force
        self.force = force + min(max(target - force, -self.fall), self.rise)
        self.pressing = self.force > 0.0

    def govern(self, position: np.ndarray, aim: np.ndarray, gain: float, tool_position: np.ndarray) -> None:
        """The governed approach to the declared contact obstacles, on ``aim`` (m, in place) from the
        reference tool ``position``; ``gain`` is the share α of the error the IK closes per step; the
        plane it shows the master goes through the measured ``tool_position``. Off while the tool is on
        a measured surface. :attr:`governed` says whether it slowed the step."""
        self.governed = False
        self._governed_for = max(self._governed_for - self.dt, 0.0)
        if self.surface.active:
            return
        for obstacle in self.obstacles:
            distance, normal = obstacle.signed_distance(position)
            distance -= self.tool_radius
            speed = self.touch_speed + self.approach_rate * max(distance - self.model_tolerance, 0.0)
            into = -gain * float(normal @ (aim - position))
            slowed = into > speed * self.dt
            if slowed:
                aim += normal * ((into - speed * self.dt) / gain)
            lead = float(normal @ (tool_position - aim)) - GOVERN_LEAD
            if lead > 0.0 and distance < self.model_tolerance:
                aim += normal * lead
                slowed = True
            if slowed:
                self.governed = True
                self._governed_normal[:] = normal
                self._governed_point[:] = tool_position
                self._governed_for = GOVERNED_HOLD_S

    def press_wrench(self, tool_position: np.ndarray) -> np.ndarray:
        """Refill and return :attr:`wrench` = [−F n; 0] (N, base axes, at the tool point) for the measured
        ``tool_position``, faded off the plane (module docstring)."""
        wrench = self.wrench
        wrench.fill(0.0)
        if self.force > 0.0:
            height = self.surface.height(tool_position)
            outside = min(max(1.0 - height / TOUCHING, 0.0), 1.0)
            through = min(max(2.0 + height / self.give, 0.0), 1.0)
            wrench[:3] = (-self.force * outside * through) * self.surface.normal
        return wrench
