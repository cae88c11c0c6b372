"""How the tool meets the obstacles it may touch: a governed approach and a press of bounded, normal force.

The slave is position-controlled, and a position-controlled press goes wrong on a stiff surface. The
joints' stiffness K (the torque layer's K_P) turns a reference offset δX into a wrench at the tool
W = K_x δX, K_x = (J K⁻¹ Jᵀ)⁻¹, and n, the surface normal, is rarely an eigenvector of K_x: a
reference pushed straight into the surface pushes the tool sideways too (here 0.75 N per newton
pressed), it slides against friction, and the stick-slip makes the contact chatter; the offset
that would press along n alone needs the reference centimetres inside and turned, where the arm's
other links cannot go. So, per contact obstacle, with d the signed distance of a tool sphere
(radius r) to the obstacle and n the outward normal there:

- **Governed approach** (reference outside). The IK moves the tool by α (p_aim − p) per step; its
  component into the obstacle is held to v(d) dt with

      v(d) = v_touch + κ · max(d, 0)

  — the form of a velocity damper: far away it does not bind, closer the approach slows
  exponentially with time constant 1/κ, and the tool touches at v_touch, so the impact is what a
  tool arriving at v_touch gives, whatever speed the operator came in with.
- **Normal press** (operator's target inside, by p). The target is put back on the surface,
  p_s = p* + p n, so the reference holds the tool where it touches, and the press is a wrench of the
  torque layer's, τ_press = Jᵀ(q) [−F n; 0], with

      F = k_n · min(p, p_max)   (rising or falling at most ρ per second)

  so along its normal the contact behaves like a spring of stiffness k_n up to the force k_n p_max,
  and tangentially the tool goes where the operator takes it, with no sideways force of the press's
  making. The force is bounded however far the operator pushes, and once the operator is beyond
  p_max it no longer depends on the stylus position, so the loop through the operator's hand has no
  gain left to oscillate with. The press acts only on a tool that touches: it rises only while the
  measured tool is within :data:`TOUCHING` of the surface, is applied in full between the surface
  and ``give`` inside it, and fades to nothing :data:`TOUCHING` outside and ``give`` further in
  (pushing a tool that is not on the surface would fling it: at the approach, into the surface; a
  surface that gives way, through it).

:attr:`ContactGuard.pressing` says whether a press is commanded, so that the torque layer's
integrator stands still while a contact holds the tool back.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from retarget.conditioning import ConditionedTarget
from robots.obstacles import Obstacle

#: Speed at which the tool touches a contact obstacle (m/s).
TOUCH_SPEED = 0.01
#: Rate of the approach's slow-down (1/s): the allowed approach speed grows by this per metre of gap.
APPROACH_RATE = 5.0
#: The press's stiffness along the contact normal (N/m), and how far the operator's push counts (m).
PRESS_STIFFNESS = 800.0
MAX_PENETRATION = 0.01
#: Fastest rise or fall of the press force (N/s).
FORCE_RATE = 60.0
#: The measured tool counts as touching a surface this close to it (m).
TOUCHING = 0.2e-3
#: Measured penetration beyond which the press fades out, should the surface give way (m).
GIVE = 0.005


class ContactGuard:
    """The rules of the module docstring for the ``obstacles`` with ``contact`` set (others are ignored:
    the IK's collision constraints keep every link out of those); ``dt`` is the cycle (s)."""

    def __init__(
        self,
        obstacles: Sequence[Obstacle],
        tool_radius: float,
        dt: float,
        touch_speed: float = TOUCH_SPEED,
        approach_rate: float = APPROACH_RATE,
        stiffness: float = PRESS_STIFFNESS,
        max_penetration: float = MAX_PENETRATION,
        force_rate: float = FORCE_RATE,
        give: float = GIVE,
    ) -> None:
        self.obstacles = tuple(o for o in obstacles if o.contact)
        self.tool_radius = tool_radius
        self.dt = dt
        self.touch_speed = touch_speed
        self.approach_rate = approach_rate
        self.stiffness = stiffness
        self.max_penetration = max_penetration
        self.force_step = force_rate * dt
        self.give = give
        #: Per contact obstacle, the press force (N) and its normal.
        self.force = np.zeros(len(self.obstacles))
        self.normals = np.zeros((len(self.obstacles), 3))
        self.pressing = False
        self.governed = False
        self.wrench = np.zeros(6)

    def reset(self) -> None:
        """No press in force."""
        self.force.fill(0.0)
        self.pressing = False

    def press(self, tool_position: np.ndarray, goal: ConditionedTarget) -> None:
        """The normal press on the operator's ``goal`` (in place): a goal inside a contact obstacle is put
        back on its surface, its velocity kept to the surface's tangent, and, while the measured
        ``tool_position`` touches the surface, the press force follows the depth the goal asked for."""
        pressing = False
        for k, obstacle in enumerate(self.obstacles):
            depth, outward = obstacle.signed_distance(goal.position)
            depth -= self.tool_radius
            touching = obstacle.signed_distance(tool_position)[0] - self.tool_radius <= TOUCHING
            target = self.stiffness * min(max(-depth, 0.0), self.max_penetration) if touching else 0.0
            force = self.force[k]
            force += min(max(target - force, -self.force_step), self.force_step)
            self.force[k] = force
            if depth < 0.0:
                goal.position -= outward * depth
                goal.velocity -= outward * float(outward @ goal.velocity)
            if force > 0.0:
                pressing = True
                self.normals[k] = outward
        self.pressing = pressing

    def relax(self) -> None:
        """No operator presses (the clutch is released, the master silent): every press force ramps down
        at its rate, the normals kept, so the tool is let go of as gently as it was pressed."""
        np.maximum(self.force - self.force_step, 0.0, out=self.force)
        self.pressing = bool(np.any(self.force > 0.0))
        self.governed = False

    def govern(self, position: np.ndarray, aim: np.ndarray, gain: float) -> None:
        """The governed approach, on ``aim`` (m, in place) from the reference tool ``position`` while that is
        outside the obstacle; ``gain`` is the share α of the error the IK closes per step.
        :attr:`governed` says whether it slowed the step."""
        self.governed = False
        for obstacle in self.obstacles:
            distance, normal = obstacle.signed_distance(position)
            distance -= self.tool_radius
            if distance < 0.0:
                continue
            allowed = (self.touch_speed + self.approach_rate * distance) * self.dt
            into = -gain * float(normal @ (aim - position))
            if into > allowed:
                aim += normal * ((into - allowed) / gain)
                self.governed = True

    def press_wrench(self, tool_position: np.ndarray) -> np.ndarray:
        """Refill and return :attr:`wrench` = Σ [−F n; 0] (N, base axes, at the tool point) for the
        measured ``tool_position``, each press faded off the surface (module docstring)."""
        wrench = self.wrench
        wrench.fill(0.0)
        for k, obstacle in enumerate(self.obstacles):
            if self.force[k] > 0.0:
                depth = obstacle.signed_distance(tool_position)[0] - self.tool_radius
                outside = min(max(1.0 - depth / TOUCHING, 0.0), 1.0)
                through = min(max(2.0 + depth / self.give, 0.0), 1.0)
                wrench[:3] -= (self.force[k] * outside * through) * self.normals[k]
        return wrench

    def press_normal(self) -> np.ndarray:
        """The outward normal of the obstacle pressed hardest (base frame)."""
        return self.normals[int(np.argmax(self.force))]
