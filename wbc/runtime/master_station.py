"""The master's side of a session: :class:`MasterStation` (device → link; feedback force → passivity
layer → device) and :class:`MasterProcess`, which runs a simulated Touch's station in a process of
its own.

Why a process. With the hardware, the Touch's servo loop (OpenHaptics' scheduler, on the master PC)
and the arm's controller never share a core. A paced simulated session that runs both in one loop
charges the operator's simulation (script, hand model, the master's end of the link: ~110 µs a
cycle here) to the controller's deadline. In its own process the master paces itself by sleeping, on
the other core, and the slave's loop meets its deadline alone. The master keeps an absolute
schedule: its cycle k starts at t₀ + k·dt, and a late cycle is caught up at once, not dropped. The
simulated hand therefore stays on the wall clock, as a person's hand would.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import socket
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from retarget.local_surface import LocalSurface
from retarget.passivity import PassivityController
from retarget.thermal import ThermalLimit
from robots.interfaces import BUTTON_CLUTCH, MasterDevice, MasterSample
from sim.network import ImpairedLink, NetworkConfig
from sim.touch_sim import SimulatedTouch, Waypoint
from wbc.control.settings import MASTER_DAMPING, SURFACE_DAMPING, SURFACE_STIFFNESS, ControllerSettings
from wbc.link.endpoint import LinkEndpoint
from wbc.link.packets import SlaveFeedback
from wbc.link.udp import UdpLink
from wbc.record.recorder import Recorder, read_recording
from wbc.runtime.errors import SessionError
from wbc.runtime.force_control import ForceRequest
from wbc.timing.loop import Schedule, run_loop

#: The master stops rendering a force that has not been refreshed for this long (s).
FORCE_TIMEOUT_S = 0.02
#: How long the master process may take to start (spawn, imports, socket) before it counts as failed (s).
START_TIMEOUT_S = 60.0


class MasterStation:
    """The master's side of one cycle: read the stylus, take the slave's newest feedback, render the
    surface the slave touches itself (:mod:`retarget.local_surface`) and send the sample with the force
    the operator presses it with; render that surface's force, the slave's reflected force and the
    master's own damping, within the motors' thermal budget (:mod:`retarget.thermal`) and through the
    passivity layer.

    When the link opens a new session after its first (the slave restarted, or the link was lost for
    longer than the re-handshake time), the clutch is withheld from the samples sent until the operator
    has let go of it: motion resumes only on a fresh press, never on a clutch held through the outage.
    The operator's force requests (:attr:`force_request`) go out as CONTROL messages until the slave's
    feedback shows them. ``feedback`` is a copy of the newest feedback, ``feedback_time`` when it came.
    """

    def __init__(
        self,
        device: MasterDevice,
        link: LinkEndpoint | ImpairedLink,
        dt: float,
        passivity: bool = True,
        advance: Callable[[float], object] | None = None,
        damping: float = MASTER_DAMPING,
        surface_stiffness: float = SURFACE_STIFFNESS,
        surface_damping: float = SURFACE_DAMPING,
    ) -> None:
        """``advance(dt)`` steps a simulated device (None for a real one, whose servo loop is its own);
        ``damping`` (N·s/m) is rendered against the stylus velocity; ``surface_stiffness`` (N/m) and
        ``surface_damping`` (N·s/m) are the rendered surface's."""
        if not (math.isfinite(damping) and damping >= 0.0):
            raise ValueError(f"MasterStation.damping must be finite and ≥ 0 (N·s/m), got {damping!r}")
        self.device = device
        self.link = link
        self.dt = dt
        self.advance = advance
        self.passivity = PassivityController(dt, enabled=passivity)
        self.thermal = ThermalLimit(dt)
        self.surface = LocalSurface(dt, surface_stiffness, surface_damping)
        self.damping = float(damping)
        self.command = np.zeros(3)
        self.rendered = np.zeros(3)
        self._damped = np.zeros(3)
        self._at_rest = np.zeros(3)  # the device velocity while no sample has been read
        self.sample: MasterSample | None = None
        self.send_errors = 0
        self._force_time = -math.inf
        self.feedback = SlaveFeedback()
        self.feedback_time = -math.inf
        self.feedback_count = 0
        self.force_request = ForceRequest()
        self.clutch_withheld = 0
        self._sessions = 0
        self._await_release = False
        self._released = MasterSample()

    @classmethod
    def from_settings(
        cls,
        device: MasterDevice,
        link: LinkEndpoint | ImpairedLink,
        settings: ControllerSettings,
        advance: Callable[[float], object] | None = None,
    ) -> MasterStation:
        """The station as the settings tree has it: its period ``dt``, the passivity layer on or off
        (``force.passivity``), the damping and the rendered surface (the ``master`` block)."""
        master = settings.master
        return cls(
            device,
            link,
            settings.dt,
            settings.force.passivity,
            advance=advance,
            damping=master.damping,
            surface_stiffness=master.surface_stiffness,
            surface_damping=master.surface_damping,
        )

    def tick(self, now: float) -> None:
        if self.advance is not None:
            self.advance(self.dt)
        self.sample = sample = self.device.read()
        feedback = self.link.poll()
        if feedback is not None:
            self.command[:] = feedback.force
            self._force_time = now
            self.feedback.copy_from(feedback)
            self.feedback_time = now
            self.feedback_count += 1
        fresh = now - self._force_time <= FORCE_TIMEOUT_S
        velocity = sample.velocity if sample is not None else self._at_rest
        if sample is not None:
            normal = self.feedback.surface_normal if fresh else None
            wall = self.surface.update(
                normal, float(self.feedback.surface_offset[0]), sample.position, velocity
            )
        else:
            wall = self.surface.force
        control = self.force_request.due(self.feedback if self.feedback_count else None, now)
        if control is not None:
            self.link.send(control)
        elif not fresh:
            self.command[:] = 0.0
        wanted = self._damped
        np.multiply(velocity, -self.damping, out=wanted)
        wanted += self.command
        wanted += wall
        allowed = self.thermal.limit(wanted)
        if sample is not None:
            # The operator presses with what the device renders: the surface's force, as far as the motors'
            # budget lets it through.
            wanted_sq = float(wanted @ wanted)
            share = math.sqrt(float(allowed @ allowed) / wanted_sq) if wanted_sq > 0.0 else 1.0
            sample.surface_force[0] = self.surface.pressing_force * share
            try:
                self.link.send(self._outgoing(sample))
            except ValueError:
                self.send_errors += 1
        self.rendered[:] = self.passivity.update(allowed, velocity)
        self.device.write_force(self.rendered)

    def _outgoing(self, sample: MasterSample) -> MasterSample:
        """``sample``, or a copy with the clutch released while a new session waits for a fresh press."""
        sessions = self.link.counters.sessions
        if sessions != self._sessions:
            self._await_release = self._sessions > 0
            self._sessions = sessions
        if not self._await_release:
            return sample
        if not sample.clutch:
            self._await_release = False
            return sample
        self.clutch_withheld += 1
        self._released.copy_from(sample)
        self._released.buttons = sample.buttons & ~BUTTON_CLUTCH
        return self._released


@dataclass(frozen=True)
class MasterJob:
    """What the master process needs: the operator script, the slave's address, the controller's
    settings (the station's, :meth:`MasterStation.from_settings`), the link's impairments and packet
    age limit, the most cycles it may run (it runs until stopped; the slave's loop, which does not
    catch up after a deadline miss, ends a little after its nominal duration), and the file it streams
    its recording to (:class:`~wbc.record.recorder.Recorder`; a temporary file when None)."""

    waypoints: tuple[Waypoint, ...]
    peer: tuple[str, int]
    settings: ControllerSettings
    network: NetworkConfig
    max_age: float
    cycles: int
    record_path: str | None = None


@dataclass
class MasterRecord:
    """What the master process did, one row per cycle k (started at t₀ + k·dt, period ``dt``): the force
    it rendered (N) and the passivity observer's energy (J); how many cycles started more than a
    period late and the passivity controller's activations."""

    dt: float
    rendered: np.ndarray
    energy: np.ndarray
    late_cycles: int
    passivity_activations: int

    def at(self, elapsed: np.ndarray) -> dict[str, np.ndarray]:
        """The master's signals as the slave saw them: at each slave cycle's start (s after t₀), the
        newest master cycle begun by then (sample and hold; NaN if the master ran no cycle)."""
        if len(self.energy) == 0:
            return {
                "master_force": np.full((len(elapsed), 3), np.nan),
                "po_energy": np.full((len(elapsed), 1), np.nan),
            }
        index = np.clip(np.floor(elapsed / self.dt).astype(int), 0, len(self.energy) - 1)
        return {"master_force": self.rendered[index], "po_energy": self.energy[index, None]}


class MasterProcess:
    """A simulated Touch's :class:`MasterStation` in a child process (module docstring).

    Construction starts the process and returns once its link is open; :meth:`start` gives it the
    time t₀ (``time.monotonic``) of cycle 0; :meth:`check` raises if the child has failed since (cheap
    enough to call every hundred cycles); :meth:`stop` ends it after its current cycle and returns
    the :class:`MasterRecord`, its signals mapped from the child's recording (``job.record_path``).
    A failure of the child is raised here as a :class:`~wbc.runtime.errors.SessionError`, one line
    (the child's exception), the child's traceback kept as a note for ``teleop --debug``. The child
    ignores SIGINT: a Ctrl-C in the terminal reaches the whole process group, and the parent ends the
    child.
    """

    def __init__(self, job: MasterJob) -> None:
        self._scratch: Path | None = None  # the recording's folder when the job names none
        if job.record_path is None:
            self._scratch = Path(tempfile.mkdtemp(prefix="wbc-master-"))
            job = dataclasses.replace(job, record_path=str(self._scratch / "master.f64"))
        self._job = job
        # A fresh interpreter (``python -m wbc.runtime.master_station``), not a fork of one holding MuJoCo
        # and EGL, nor multiprocessing's spawn, which re-runs the caller's main script; it talks over a
        # socket pair.
        ours, theirs = socket.socketpair()
        with theirs:
            command = [sys.executable, "-m", "wbc.runtime.master_station", str(theirs.fileno())]
            self._process = subprocess.Popen(command, pass_fds=(theirs.fileno(),))
        self._connection = Connection(ours.detach())
        self._connection.send(job)
        self._expect("ready", START_TIMEOUT_S)

    def start(self, t0: float) -> None:
        self._connection.send(t0)

    def check(self) -> None:
        """Raise the child's failure, if it has failed or ended: while it runs it sends nothing."""
        if self._connection.poll():
            self._expect("report", 0.0)
            self.close()
            raise SessionError("the master process reported before it was stopped")

    def stop(self) -> MasterRecord:
        self._connection.send(None)
        late, activations = self._expect("record", START_TIMEOUT_S)
        self._process.wait(timeout=5.0)
        signals = read_recording(Path(self._job.record_path))
        return MasterRecord(
            self._job.settings.dt, signals["master_force"], signals["po_energy"][:, 0], late, activations
        )

    def close(self) -> None:
        """Stop the child if it still runs and remove a recording folder of its own (idempotent; the
        arrays of a returned :class:`MasterRecord` stay mapped)."""
        if self._process.poll() is None:
            self._process.terminate()
            self._process.wait(timeout=5.0)
        self._connection.close()
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)

    def _expect(self, what: str, timeout: float):
        try:
            if not self._connection.poll(timeout):
                raise SessionError(f"the master process sent no {what} within {timeout:.0f} s")
            kind, payload = self._connection.recv()
        except (EOFError, OSError) as error:
            self.close()
            raise SessionError(f"the master process ended before sending its {what} ({error!r})") from None
        except SessionError:
            self.close()
            raise
        if kind == "error":
            self.close()
            last = next((line for line in reversed(payload.splitlines()) if line.strip()), "unknown")
            failure = SessionError(f"the master process failed: {last.strip()}")
            failure.add_note(f"the master process's traceback:\n{payload}")
            raise failure
        return payload


def _serve(job: MasterJob, connection: Connection) -> None:
    """The child: open the link, report ready, wait for t₀, run cycles on the absolute schedule
    t₀ + k·dt (sleeping until each) until told to stop or ``job.cycles`` are done, send back the
    record."""
    try:
        touch = SimulatedTouch(job.waypoints)
        dt = job.settings.dt
        # The link stamps each packet with its cycle's due time t₀ + k·dt: the instant the hand was where
        # the sample says, even when a late cycle is caught up (sent after its time, with the ones after).
        due = [0.0]
        link = ImpairedLink(
            UdpLink.master_end(job.peer, max_age=job.max_age, clock=lambda: due[0]), job.network
        )
        station = MasterStation.from_settings(touch, link, job.settings, advance=touch.step)
        recorder = Recorder(Path(job.record_path) if job.record_path is not None else None)
        recorder.bind("master_force", station.rendered)
        recorder.bind_scalar("po_energy", lambda: station.passivity.energy)
        recorder.allocate()
        connection.send(("ready", None))
        t0 = connection.recv()
        told = [False]

        def step(k: int, now: float) -> bool:
            if connection.poll():
                told[0] = True
                return True
            due[0] = t0 + k * dt
            station.tick(now)
            recorder.record()
            return False

        result = run_loop(step, dt, Schedule.CATCH_UP, cycles=job.cycles, start=t0, idle=recorder.flush_block)
        late, stopped = result.misses, told[0]
        touch.close()
        link.close()
        recorder.close()
        activations = station.passivity.counters.activations
        if not stopped:
            connection.recv()  # the stop
        connection.send(("record", (late, activations)))
    except BaseException:  # noqa: BLE001 — whatever stops the child is reported to the parent
        connection.send(("error", traceback.format_exc()))
    finally:
        connection.close()


if __name__ == "__main__":  # the child of MasterProcess: its end of the socket pair is argv[1]
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent ends the child (class docstring)
    from wbc.runtime import (
        master_station,
    )  # the package's classes, not __main__'s, so the parent can unpickle them

    channel = Connection(int(sys.argv[1]))
    master_station._serve(channel.recv(), channel)
