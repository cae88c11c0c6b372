"""The gripper's command from the stylus's second button: 0 open, 1 closed, moved at the fingers' speed.

On an arm with a gripper the second button (``BUTTON_AUX``) is the gripper's, in one of two modes:
``toggle`` — each press (a rising edge) flips the goal between open and closed, so a grasp is held
without holding the button through a carry; ``hold`` — closed while the button is held. The command
then moves toward its goal at no more than the fingers' speed, c ← c + clip(goal − c, ±v Δt / s), with
s the fingers' stroke (open − closed): the servo never lags a jump it cannot follow, and the logged
command is what the fingers were asked for. :attr:`GripperCommand.opening` says the fingers are being
opened: whatever they held is being let go of, so the controller forgets its weight and the surface it
touched through it until they are open, and weighs the tool afresh from there. Force feedback's own
switch is then the master's ``f`` key (:mod:`wbc.runtime.operator_keys`), which stays where it is on
every arm. A cycle without a sample (a silent master) keeps the goal: a grasp is never dropped because
packets are late.
"""

from __future__ import annotations

import math

from robots.arms.spec import GripperSpec
from robots.interfaces import BUTTON_AUX

GRIPPER_MODES = ("toggle", "hold")


class GripperCommand:
    """The module docstring's command for ``gripper`` at period ``dt`` in ``mode``."""

    def __init__(self, gripper: GripperSpec, dt: float, mode: str = "toggle") -> None:
        if mode not in GRIPPER_MODES:
            raise ValueError(f"gripper mode must be one of {', '.join(GRIPPER_MODES)}, got {mode!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"GripperCommand.dt must be > 0 s, got {dt}")
        self.mode = mode
        self.step_size = gripper.speed_mps * dt / (gripper.open_m - gripper.closed_m)
        self.goal = 0.0
        self.command = 0.0
        self._held = False

    def reset(self) -> None:
        """Open, the button released."""
        self.goal = self.command = 0.0
        self._held = False

    @property
    def opening(self) -> bool:
        """The command moves toward open (module docstring)."""
        return self.goal < self.command

    def update(self, buttons: int | None) -> float:
        """The command this cycle, from the newest sample's ``buttons`` (None: no sample this cycle)."""
        if buttons is not None:
            held = bool(buttons & BUTTON_AUX)
            if self.mode == "hold":
                self.goal = 1.0 if held else 0.0
            elif held and not self._held:
                self.goal = 1.0 - self.goal
            self._held = held
        change = min(max(self.goal - self.command, -self.step_size), self.step_size)
        self.command += change
        return self.command
