"""The real HEBI X-Series arm as a :class:`robots.interfaces.Backend`, streamed through hebi-py.

Each cycle ``write`` sends one preallocated ``GroupCommand`` carrying the three set-points the
modules' own cascaded loops track (control strategy 4: position PID → velocity PID → effort PID,
each with feed-forward):

    position = ArmCommand.q,   velocity = ArmCommand.dq,   effort = ArmCommand.tau (feed-forward)

where a NaN entry means "no set-point for that loop on that joint". ``read`` refills one
preallocated ``ArmState`` from the newest ``GroupFeedback`` (position, velocity, effort; the effort
is the series-elastic torque). ``wrench`` stays NaN: X-series modules have no wrist force/torque
sensor, so any tool wrench has to be estimated upstream (e.g. w ≈ J⁻ᵀ·(τ − g(q))).

Timing: the group's background thread requests feedback at ``feedback_hz``; ``read`` never waits
for it (``get_next_feedback(timeout_ms=0)``), because the control loop owns the clock and a 1 kHz
loop must not block for the 500 ms hebi-py default. A cycle with no new feedback keeps the previous
state (its ``t`` unchanged, so a consumer can see the age) and is counted in
:attr:`HebiCounters.stale_reads`; when no feedback has arrived for ``feedback_timeout_s`` the read
raises :class:`HebiFeedbackLostError`, since controlling on a state that old is unsafe. The very first
read is the exception: it polls until the group's first feedback (up to that timeout), so a state
that was never measured is never served. The modules
drop any command older than ``command_lifetime_ms`` (they go limp), so a dead loop cannot leave the
arm driven.

A gripper (the A-2085-06G's, or any one-module gripper of the same family) is driven the way
``hebi.arm.Gripper`` drives it: the command's ``gripper`` entry g (0 open to 1 closed) becomes the
module's effort g·close + (1 − g)·open. Once commanded, the newest effort goes with every arm command
(a NaN entry, as parking's commands carry, keeps it), so a grasp holds while the arm is driven and
lapses with it, after the command lifetime. Its opening is not measured (``ArmState.gripper`` stays NaN): the
spool's angle maps to finger travel only through the gripper's own calibration.

hebi-py is imported lazily: the package works without the ``hebi`` extra, and using this module
without it raises an ImportError naming ``pip install wbc-teleop[hebi]``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from robots.a2085 import FAMILY, JOINT_NAMES
from robots.errors import ConfigurationError, DeviceUnavailableError
from robots.interfaces import ArmCommand, ArmState

#: The kit's gains file (control strategy 4, values of HEBI's ``gains/A-2085-06.xml``).
GAINS_FILE = Path(__file__).parents[1] / "data" / "A-2085-06_gains.xml"

#: Default feedback request rate (Hz); the backend's control period is its inverse.
DEFAULT_FEEDBACK_HZ = 1000.0
#: Default command lifetime (ms): hebi.arm's default; the modules go limp 0.1 s after the last command.
DEFAULT_COMMAND_LIFETIME_MS = 100
#: Default time without feedback after which ``read`` gives up (s).
DEFAULT_FEEDBACK_TIMEOUT_S = 0.25
#: Poll period while waiting for the group's first feedback (s).
FIRST_FEEDBACK_POLL_S = 5e-4
#: Default discovery time before the group request (s), and how long that request waits (ms).
DEFAULT_LOOKUP_WAIT_S = 2.0
DEFAULT_TIMEOUT_MS = 500
#: The gripper spool's efforts (N·m) closed and open: HEBI's arm examples' values for its gripper.
GRIPPER_CLOSE_EFFORT = -5.0
GRIPPER_OPEN_EFFORT = 1.0


class HebiUnavailableError(DeviceUnavailableError):
    """No HEBI group with the requested family and names could be found on the network."""


class HebiGainsError(ConfigurationError):
    """A gains file was rejected by libhebi, held no gains, or was not acknowledged by the modules."""


class HebiFeedbackLostError(DeviceUnavailableError):
    """No feedback has arrived from the modules for longer than the feedback timeout."""


class HebiMissingError(DeviceUnavailableError, ImportError):
    """hebi-py is not installed (an ImportError too, for code that checks for one)."""


def import_hebi() -> ModuleType:
    """The ``hebi`` module, or HebiMissingError telling how to install it."""
    try:
        import hebi
    except ImportError as exc:
        raise HebiMissingError(
            "the HEBI backend needs hebi-py; install it with `pip install wbc-teleop[hebi]`"
        ) from exc
    return hebi


@dataclass
class HebiCounters:
    """What happened on the wire: fresh feedback packets, cycles without new feedback, failed sends."""

    feedback: int = 0
    stale_reads: int = 0
    send_failures: int = 0


class HebiBackend:
    """A HEBI group driven by position/velocity/effort set-points (see the module docstring).

    Build it with :meth:`connect` (lookup on the network) or directly from an existing hebi-py
    ``Group`` (dependency injection, e.g. ``hebi.util.create_imitation_group(6)``). The constructor
    sets the group's feedback frequency and command lifetime. ``clock`` (s, monotonic) stamps
    ``ArmState.t`` and times the feedback timeout.
    """

    def __init__(
        self,
        group: Any,
        *,
        feedback_hz: float = DEFAULT_FEEDBACK_HZ,
        command_lifetime_ms: int = DEFAULT_COMMAND_LIFETIME_MS,
        feedback_timeout_s: float = DEFAULT_FEEDBACK_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
        gripper_group: Any = None,
        gripper_efforts: tuple[float, float] = (GRIPPER_CLOSE_EFFORT, GRIPPER_OPEN_EFFORT),
    ) -> None:
        """``gripper_group``: the gripper's own one-module group (None: the arm has none), closed and
        opened with ``gripper_efforts`` (N·m; module docstring)."""
        hebi = import_hebi()
        if group is None:
            raise ValueError("HebiBackend needs a hebi Group, got None")
        check_options(
            feedback_hz=feedback_hz,
            command_lifetime_ms=command_lifetime_ms,
            feedback_timeout_s=feedback_timeout_s,
        )
        self._hebi = hebi
        self._group = group
        self.size = int(group.size)
        group.feedback_frequency = float(feedback_hz)
        group.command_lifetime = command_lifetime_ms
        self._dt = 1.0 / float(feedback_hz)
        self._feedback_timeout_s = float(feedback_timeout_s)
        self._clock = clock
        self._command = hebi.GroupCommand(self.size)
        self._feedback = hebi.GroupFeedback(self.size)
        self._state = ArmState(
            q=np.zeros(self.size),
            dq=np.zeros(self.size),
            tau=np.zeros(self.size),
            wrench=np.full(6, np.nan),
        )
        self._inf_mask = np.zeros(self.size, dtype=bool)
        self._last_feedback_time = clock()
        self._lookup: Any = None  # set by connect(): discovery stays alive as long as the group
        self._closed = False
        self.counters = HebiCounters()
        self._gripper_group = gripper_group
        self._gripper_commanded = False
        #: The gripper, driven as ``hebi.arm`` drives one (None: the arm has none).
        self.gripper = None
        if gripper_group is not None:
            gripper_group.command_lifetime = command_lifetime_ms
            self.gripper = hebi.arm.Gripper(gripper_group, *gripper_efforts)

    @classmethod
    def connect(
        cls,
        family: str = FAMILY,
        names: Sequence[str] = JOINT_NAMES,
        lookup_wait_s: float = DEFAULT_LOOKUP_WAIT_S,
        timeout_ms: int = DEFAULT_TIMEOUT_MS,
        feedback_hz: float = DEFAULT_FEEDBACK_HZ,
        command_lifetime_ms: int = DEFAULT_COMMAND_LIFETIME_MS,
        gains_file: str | Path | None = None,
        feedback_timeout_s: float = DEFAULT_FEEDBACK_TIMEOUT_S,
        gripper: str | None = None,
        gripper_close_effort: float = GRIPPER_CLOSE_EFFORT,
        gripper_open_effort: float = GRIPPER_OPEN_EFFORT,
    ) -> HebiBackend:
        """Find the arm by family and module names and stream to it; with ``gripper`` (a module name in
        the same family) its gripper too, closed and opened with the two efforts (module docstring).

        Starts a ``hebi.Lookup`` (broadcast discovery), lets it run for ``lookup_wait_s``, then asks
        for the group with ``get_group_from_names([family], names, timeout_ms)``. If ``gains_file``
        is given it is loaded and sent with acknowledgement (:meth:`load_gains`); pass
        :data:`GAINS_FILE` for the kit's gains.

        Raises HebiUnavailableError naming the family, names, wait and timeout (and the modules that
        were visible) when no such group answers.
        """
        hebi = import_hebi()
        check_options(
            family=family,
            names=names,
            lookup_wait_s=lookup_wait_s,
            timeout_ms=timeout_ms,
            gripper=gripper,
            gripper_close_effort=gripper_close_effort,
            gripper_open_effort=gripper_open_effort,
        )
        names = list(names)
        lookup = hebi.Lookup()
        time.sleep(lookup_wait_s)
        group = lookup.get_group_from_names([family], names, timeout_ms=timeout_ms)
        if group is None:
            visible = ", ".join(f"{e.family}/{e.name}" for e in lookup.entrylist) or "none"
            raise HebiUnavailableError(
                f"no HEBI group with family {family!r} and names {names} answered: discovery ran "
                f"{lookup_wait_s} s, then get_group_from_names waited {timeout_ms} ms. "
                f"Modules visible: {visible}. Check power, network and the modules' family/names."
            )
        if group.size != len(names):
            raise HebiUnavailableError(
                f"HEBI lookup for family {family!r} returned {group.size} modules, "
                f"expected {len(names)} ({names})"
            )
        # The first feedback proves the modules answer; it also matters to libhebi 2.24, which can hang
        # releasing a group whose feedback thread never ran (seen with imitation groups, tests/).
        if group.get_next_feedback(timeout_ms=timeout_ms) is None:
            raise HebiUnavailableError(
                f"the HEBI group {family!r} {names} was found but sent no feedback within {timeout_ms} ms"
            )
        spool = None
        if gripper is not None:
            spool = lookup.get_group_from_names([family], [gripper], timeout_ms=timeout_ms)
            if spool is None:
                raise HebiUnavailableError(
                    f"no HEBI gripper module {family!r}/{gripper!r} answered within {timeout_ms} ms"
                )
        backend = cls(
            group,
            feedback_hz=feedback_hz,
            command_lifetime_ms=command_lifetime_ms,
            feedback_timeout_s=feedback_timeout_s,
            gripper_group=spool,
            gripper_efforts=(gripper_close_effort, gripper_open_effort),
        )
        backend._lookup = lookup
        if gains_file is not None:
            backend.load_gains(gains_file, timeout_ms=timeout_ms)
        return backend

    @property
    def dt(self) -> float:
        """Control period (s): the inverse of the feedback frequency."""
        return self._dt

    @property
    def group(self) -> Any:
        """The hebi-py group (for logging, info requests and the like)."""
        return self._group

    def read(self) -> ArmState:
        """The newest measured state, refilled in place (the same object every call).

        q ← feedback.position (rad), dq ← feedback.velocity (rad/s), tau ← feedback.effort (N·m),
        t ← clock() at the read that brought fresh feedback; wrench stays NaN. Without new
        feedback the previous state is returned unchanged and counted; after
        ``feedback_timeout_s`` without any, HebiFeedbackLostError. The first read returns a measured
        state or raises: it waits (polling) for the group's first feedback, up to ``feedback_timeout_s``.
        """
        self._check_open()
        now = self._clock()
        if self._group.get_next_feedback(timeout_ms=0, reuse_fbk=self._feedback) is None:
            if self.counters.feedback == 0:
                now = self._await_first_feedback()
                return self._refill(now)
            self.counters.stale_reads += 1
            silent = now - self._last_feedback_time
            if silent > self._feedback_timeout_s:
                raise HebiFeedbackLostError(
                    f"no feedback from the HEBI group for {silent:.3f} s "
                    f"(timeout {self._feedback_timeout_s} s, {self.counters.stale_reads} stale reads)"
                )
            return self._state
        return self._refill(now)

    def _refill(self, now: float) -> ArmState:
        """The state from the feedback just received, stamped ``now``."""
        state = self._state
        self._feedback.get_position(state.q)
        self._feedback.get_velocity(state.dq)
        self._feedback.get_effort(state.tau)
        state.t = now
        self._last_feedback_time = now
        self.counters.feedback += 1
        return state

    def _await_first_feedback(self) -> float:
        """Poll (never block in libhebi) until the first feedback arrives, at most ``feedback_timeout_s``
        of wall time; returns the clock then. Before it the state holds no measurement — zeros that, fed
        to a controller as the arm's pose, would command the arm to jump there — so it is never served."""
        deadline = time.monotonic() + self._feedback_timeout_s
        while self._group.get_next_feedback(timeout_ms=0, reuse_fbk=self._feedback) is None:
            if time.monotonic() > deadline:
                raise HebiFeedbackLostError(
                    f"no feedback from the HEBI group yet, {self._feedback_timeout_s} s after it was opened: "
                    "nothing measured to start from"
                )
            time.sleep(FIRST_FEEDBACK_POLL_S)
        return self._clock()

    def write(self, command: ArmCommand) -> None:
        """Send position = q, velocity = dq, effort = tau (NaN = no set-point), and the gripper's command
        to a gripper (module docstring); nothing is sent if a field has the wrong shape or holds ±inf
        (ValueError naming it). A send the network refuses is counted in ``counters.send_failures``."""
        self._check_open()
        for name in ("q", "dq", "tau"):
            value = getattr(command, name)
            if not isinstance(value, np.ndarray) or value.shape != (self.size,):
                shape = getattr(value, "shape", type(value).__name__)
                raise ValueError(f"ArmCommand.{name} must be an array of shape ({self.size},), got {shape}")
            if np.isinf(value, out=self._inf_mask).any():
                raise ValueError(f"ArmCommand.{name} must be finite or NaN (no set-point), got {value}")
        cmd = self._command
        cmd.position = command.q
        cmd.velocity = command.dq
        cmd.effort = command.tau
        if not self._group.send_command(cmd):
            self.counters.send_failures += 1
        if self.gripper is None:
            return
        closing = float(command.gripper[0])
        if math.isfinite(closing):
            self.gripper.update(min(max(closing, 0.0), 1.0))
            self._gripper_commanded = True
        if self._gripper_commanded and not self.gripper.send():
            self.counters.send_failures += 1

    def load_gains(self, path: str | Path = GAINS_FILE, timeout_ms: int = 500) -> Any:
        """Read a HEBI gains XML file (``GroupCommand.read_gains``) and send it with acknowledgement.

        Returns the gains command that was sent. Raises FileNotFoundError if the file is missing and
        HebiGainsError if libhebi rejects it (malformed, or a per-joint list whose length is neither
        1 nor the group size), if it sets no position/velocity/effort gain, or if the modules do not
        acknowledge it within ``timeout_ms``.
        """
        self._check_open()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"HEBI gains file {path} does not exist")
        gains = self._hebi.GroupCommand(self.size)
        try:
            gains.read_gains(str(path))
        except Exception as exc:  # libhebi raises its own HEBI_Exception type
            raise HebiGainsError(
                f"libhebi rejected gains file {path}: {exc} (each field needs 1 or {self.size} values)"
            ) from exc
        if not any(np.isfinite(kp).any() for kp in (gains.position_kp, gains.velocity_kp, gains.effort_kp)):
            raise HebiGainsError(
                f"gains file {path} sets no position/velocity/effort gains (is its root <group_gains>?)"
            )
        if not self._group.send_command_with_acknowledgement(gains, timeout_ms=timeout_ms):
            raise HebiGainsError(
                f"the HEBI group did not acknowledge gains file {path} within {timeout_ms} ms"
            )
        return gains

    def close(self) -> None:
        """Stop streaming: no more commands are sent (the modules drop the last one after the
        command lifetime and go limp, wherever the arm is) and the feedback thread stops. Idempotent.
        A caller that may leave the arm moving parks it first (``teleop slave`` does:
        wbc/runtime/park.py brakes it to rest under gravity compensation and tells the user)."""
        if self._closed:
            return
        self._closed = True
        self._group.feedback_frequency = 0.0
        if self._gripper_group is not None:
            self._gripper_group.feedback_frequency = 0.0

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("HebiBackend is closed")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


#: Each option of :meth:`HebiBackend.connect` and the constructor: its test, and what it must be.
_OPTIONS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "family": (lambda v: isinstance(v, str) and bool(v), "a non-empty string"),
    "names": (
        lambda v: not isinstance(v, str) and len(v) > 0 and all(isinstance(n, str) and n for n in v),
        "a non-empty sequence of non-empty strings",
    ),
    "lookup_wait_s": (lambda v: _is_number(v) and v >= 0, "≥ 0 (s, finite)"),
    "timeout_ms": (lambda v: _is_int(v) and v > 0, "a positive int (ms)"),
    "feedback_hz": (lambda v: _is_number(v) and v > 0, "> 0 (Hz, finite)"),
    "command_lifetime_ms": (lambda v: _is_int(v) and v >= 0, "an int ≥ 0 (ms; 0 = forever)"),
    "feedback_timeout_s": (lambda v: _is_number(v) and v > 0, "> 0 (s, finite)"),
    "gripper": (lambda v: v is None or (isinstance(v, str) and bool(v)), "a module name or null"),
    "gripper_close_effort": (_is_number, "a finite effort (N·m)"),
    "gripper_open_effort": (_is_number, "a finite effort (N·m)"),
}


def check_options(prefix: str = "", **options: Any) -> None:
    """ConfigurationError (a ValueError) naming ``prefix`` + the first of ``options`` (keyword
    arguments of :meth:`HebiBackend.connect`) that is out of range — the one check the driver and the
    arm's config file (``prefix`` "hebi.") share."""
    for name, value in options.items():
        test, what = _OPTIONS[name]
        if not test(value):
            raise ConfigurationError(f"{prefix}{name} must be {what}, got {value!r}")
