"""The operator's force controls while a session runs: the scale of the reflected force and feedback
on/off, requested on the master (keys, :class:`ForceRequest`), carried by CONTROL packets, applied on
the slave (:func:`apply_force_control`) and acknowledged in the slave's feedback (its ``force_scale``
and the FORCE_FEEDBACK status bit).

The master resends its request every ``RESEND_S`` until the feedback shows it, and gives up after
``GIVE_UP_S``: a lost packet costs a resend, not the change. Both ends hold the scale to one bound,
:data:`~retarget.haptics.MAX_FORCE_SCALE`: the master asks for no more (and says what it asked for),
the slave refuses more. The controls belong to the session that sent them: a new session starts at
the configured scale and feedback state (:class:`~wbc.runtime.slave_station.SlaveStation`).
"""

from __future__ import annotations

import math

from retarget.haptics import MAX_FORCE_SCALE, ForceRenderer
from wbc.link.packets import ControlFlags, ForceControl, SlaveFeedback, Status

#: Seconds between resends of an unacknowledged request, and until the master gives up on it.
RESEND_S = 0.02
GIVE_UP_S = 1.0
#: Relative tolerance within which the slave's reported scale acknowledges a request.
SCALE_TOLERANCE = 1e-9


def apply_force_control(renderer: ForceRenderer, control: ForceControl) -> bool:
    """Apply a CONTROL message to the slave's renderer (scale ramped, gate ramped); False, and nothing
    changed, if its scale is not in (0, MAX_FORCE_SCALE]."""
    scale = float(control.force_scale[0])
    if not (math.isfinite(scale) and 0.0 < scale <= MAX_FORCE_SCALE):
        return False
    renderer.set_force_scale(scale)
    renderer.set_force_feedback(control.force_feedback)
    return True


class ForceRequest:
    """The master's side: what the operator asked for, resent until the slave's feedback shows it."""

    def __init__(self) -> None:
        self.message = ForceControl()
        self.pending = False
        self.acknowledged = 0
        self.given_up = 0
        self._since = -math.inf
        self._sent = -math.inf

    def request(self, scale: float, force_feedback: bool, now: float) -> None:
        """Ask for ``scale`` (clipped to (0, MAX_FORCE_SCALE]) and feedback on/off from ``now`` on."""
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"force scale: must be finite and > 0, got {scale}")
        self.message.force_scale[0] = min(scale, MAX_FORCE_SCALE)
        self.message.flags = int(ControlFlags.FORCE_FEEDBACK) if force_feedback else 0
        self.pending = True
        self._since = now
        self._sent = -math.inf

    def due(self, feedback: SlaveFeedback | None, now: float) -> ForceControl | None:
        """The message to send this cycle, or None (nothing pending, acknowledged, or not yet time)."""
        if not self.pending:
            return None
        if feedback is not None and self.shown_in(feedback):
            self.pending = False
            self.acknowledged += 1
            return None
        if now - self._since > GIVE_UP_S:
            self.pending = False
            self.given_up += 1
            return None
        if now - self._sent < RESEND_S:
            return None
        self._sent = now
        return self.message

    def shown_in(self, feedback: SlaveFeedback) -> bool:
        """True when ``feedback`` reports the requested scale and on/off state."""
        want = float(self.message.force_scale[0])
        on = bool(feedback.status & Status.FORCE_FEEDBACK)
        return on == self.message.force_feedback and abs(float(feedback.force_scale[0]) - want) <= (
            SCALE_TOLERANCE * want
        )
