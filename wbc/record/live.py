"""The live view: a running session streamed to Rerun's web viewer, which a browser on this host opens.

Two halves, so that the 1 kHz loop pays for a copy and nothing else:

- :class:`LiveStream` (in the loop's process) is bound once to the live buffers it shows (numpy arrays
  their owners refill in place, as the :class:`~wbc.record.recorder.Recorder` is). :meth:`LiveStream.tick`
  counts cycles and every ``stride``-th one (``stride = round(1 / (rate_hz · dt))``: 50 Hz of a 1 kHz
  loop is every 20th) copies them with one ``np.concatenate`` into the next row of a ring in shared
  memory, then publishes the row count. No allocation, no lock, and no system call but one ``waitpid``
  a second (below).
- A child process (a fresh interpreter, ``python -m wbc.record.live``, niced so that the loops win the
  core) owns Rerun: it serves the recording over gRPC and Rerun's web viewer over HTTP, both on
  127.0.0.1 unless told another address (``host``), draws the static scene once (the arm's URDF
  geometry, coloured as MuJoCo draws it; the table and the obstacles), then polls the ring at the stream
  rate and logs each new row: the six joint transforms, the tool target, the tracking error, the contact
  and reflected forces, the cycle and loop times. The Python logging (tens of µs per entity) never holds
  the loop's interpreter lock.

The ring protocol: row ``i`` of the run lives in slot ``i mod capacity``; the writer fills the slot, then
stores ``i + 1`` in the header. The reader copies a slot and re-reads the header: a slot the writer may
have reused meanwhile (it is ``capacity`` rows ahead) is counted as dropped, never shown torn. With
``capacity`` = every frame of the run, nothing is ever dropped.

The viewer gets the data logged before it connected (the gRPC server buffers it, up to
``server_memory_limit``, dropping the oldest beyond: memory stays flat however long the session runs
with no browser attached), so the page can be opened at any time during the run. With ``rrd_path``
the child also writes the whole stream to an .rrd file (``rerun live.rrd`` reopens it after the run).
The web viewer's files are served by the ``rerun`` binary of the same wheel (``rerun_cli``), the
only Rerun server that takes a bind address; it dies with the child (``PR_SET_PDEATHSIG``).

The live view never fails the run: if the child dies (killed, crashed), :meth:`LiveStream.tick` notices
within ``CHECK_EVERY`` frames (one ``waitpid`` a second), says so in one line and publishes nothing
more; :meth:`LiveStream.close` then reports None, and the session goes on and writes its outputs.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from urllib.parse import quote, unquote

import numpy as np

from robots.errors import DeviceUnavailableError

#: The signals a live frame carries (name → values; :data:`PER_JOINT` ones have one per joint of the
#: arm, six on the A-2085-06), bound by the runtime; see :class:`LiveStream`.
LIVE_SIGNALS = {
    "q": 6,  # measured joint positions (rad)
    "q_ref": 6,  # the smoothed joint reference (rad)
    "target_pos": 3,  # tool target (m, base frame)
    "target_rot": 9,  # tool target orientation (row-major 3×3)
    "ee_pos": 3,  # measured tool point (m)
    "contact_force": 3,  # true contact force on the tool (N, base frame; NaN where unknown)
    "wrench_force": 3,  # the force the controller reflects: sensed or estimated (N, base frame)
    "master_force": 3,  # the force commanded to the Touch (N, Touch frame)
    "engaged": 1,
    "hold": 1,
    "cycle_us": 1,  # the controller's compute time this cycle (µs)
    "loop_us": 1,  # the loop iteration's whole work, the previous cycle (µs; NaN unpaced)
}
PER_JOINT = ("q", "q_ref")
#: Bound only where the scene has objects: per object, its position (m, base frame) and rotation
#: (row-major 3×3).
OBJECT_SIGNALS = {"objects_pos": 3, "objects_rot": 9}
#: Default stream rate (Hz): smooth to the eye, 20 loop cycles per frame at 1 kHz.
DEFAULT_RATE_HZ = 50.0
#: How long the live process may take to start (imports, servers, the URDF) before it counts as failed (s).
START_TIMEOUT_S = 60.0
#: Arrow length per newton in the 3D view (m/N).
FORCE_ARROW_M_PER_N = 0.01
#: What the gRPC server keeps for a viewer that connects late (Rerun's size syntax): at 50 frames/s,
#: minutes of the stream; more is dropped oldest first, so the live process does not grow with the run.
SERVER_MEMORY_LIMIT = "64MiB"
#: The loop checks every this many frames (1 s at 50 Hz) that the live process still runs.
CHECK_EVERY = 50
#: Where the live view is served unless told otherwise: this host only.
LOOPBACK = "127.0.0.1"
APPLICATION_ID = "wbc_teleop"


class LiveViewError(DeviceUnavailableError):
    """The live view could not start (rerun-sdk missing, a port refused, the child failed); its
    message begins ``live view:``."""

    def __str__(self) -> str:
        return f"live view: {super().__str__()}"


@dataclass(frozen=True)
class Primitive:
    """One static shape of the scene, in the base frame: ``kind`` box | sphere | cylinder | capsule,
    ``size`` MuJoCo's (half extents; radius; radius and half length), ``pos`` (m), ``quat_xyzw``,
    ``rgba`` (0–1)."""

    name: str
    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class LiveScene:
    """What the viewer draws besides the stream: the arm's URDF (geometry and kinematic tree), each
    link's colour, the static primitives (table, obstacles), the objects (their shapes; their poses come
    with every frame, in order), and the master→robot rotation and force scale that map the Touch's
    force back to the base frame (f_robot = R·f_master / scale)."""

    urdf: Path
    joint_names: tuple[str, ...]
    link_rgba: Mapping[str, tuple[float, float, float, float]] = field(default_factory=dict)
    primitives: tuple[Primitive, ...] = ()
    objects: tuple[Primitive, ...] = ()
    rotation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    force_scale: float = 1.0


@dataclass(frozen=True)
class LiveJob:
    """What the live process needs: the scene, the ring file and its shape, the row layout
    (name → (first column, width); column 0 is t), the poll rate, the optional .rrd path, the address
    both servers bind and the gRPC server's memory limit."""

    scene: LiveScene
    ring_path: str
    capacity: int
    width: int
    layout: Mapping[str, tuple[int, int]]
    rate_hz: float
    rrd_path: str | None
    host: str = LOOPBACK
    server_memory_limit: str = SERVER_MEMORY_LIMIT


@dataclass(frozen=True)
class LiveReport:
    """What the live process did: frames logged, frames it found overwritten (dropped)."""

    frames: int
    dropped: int


def live_url(web_port: int, grpc_port: int, host: str = LOOPBACK) -> str:
    """The page to open: the web viewer, told to connect to the gRPC server of the recording (servers
    bound to every interface are named by this host's name)."""
    if host in ("0.0.0.0", "::", ""):
        host = socket.getfqdn()
    elif ":" in host:
        host = f"[{host}]"
    source = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{web_port}/?url={quote(source, safe='')}"


def _ring(path: str, capacity: int, width: int, mode: str) -> np.ndarray:
    """The ring as a (1 + capacity, width) float64 map; row 0's first value is the rows written."""
    return np.memmap(path, dtype=np.float64, mode=mode, shape=(1 + capacity, width))


class LiveStream:
    """The loop's side of the live view (module docstring).

    ``signals`` maps every name of :data:`LIVE_SIGNALS` to its live array (refilled in place by its
    owner); ``scalars`` may supply any of them instead as a getter called at each frame. ``dt`` is the
    loop period; ``cycles`` the run's length if known (the ring then holds every frame of it), else the
    ring holds the last 60 s; ``host`` is the address both servers bind (this host only by default),
    ``server_memory_limit`` what the gRPC server keeps for a late viewer.
    Construction starts the live process and returns once it serves; :attr:`url` is the page to open.
    :meth:`close` ends it.
    """

    def __init__(
        self,
        scene: LiveScene,
        signals: Mapping[str, np.ndarray],
        dt: float,
        scalars: Mapping[str, Callable[[], float]] | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
        cycles: int | None = None,
        rrd_path: Path | None = None,
        host: str = LOOPBACK,
        server_memory_limit: str = SERVER_MEMORY_LIMIT,
    ) -> None:
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 1.0 / dt):
            raise ValueError(f"live rate must be in (0, {1.0 / dt:g}] Hz, got {rate_hz}")
        scalars = dict(scalars or {})
        self.stride = max(1, round(1.0 / (rate_hz * dt)))
        if cycles is not None and cycles < 1:
            raise ValueError(f"live view: a run of {cycles} cycles has nothing to show")
        self.capacity = cycles // self.stride + 1 if cycles is not None else int(60.0 * rate_hz) + 1
        layout: dict[str, tuple[int, int]] = {}
        sources: list[np.ndarray] = []
        column = 1  # column 0 is t
        joints = signals["q"].size if "q" in signals else LIVE_SIGNALS["q"]
        objects = len(scene.objects)
        widths = {name: joints if name in PER_JOINT else width for name, width in LIVE_SIGNALS.items()}
        if objects:
            widths.update({name: objects * width for name, width in OBJECT_SIGNALS.items()})
        for name, width in widths.items():
            if name in scalars:
                continue
            if name not in signals:
                raise ValueError(f"live view: signal {name!r} is not bound")
            flat = signals[name].reshape(-1)
            if flat.size != width:
                raise ValueError(f"live view: signal {name!r} has {flat.size} values, expected {width}")
            layout[name] = (column, width)
            sources.append(flat)
            column += width
        arrays_end = column
        self._scalars = []
        for name, getter in scalars.items():
            if name not in LIVE_SIGNALS or LIVE_SIGNALS[name] != 1:
                raise ValueError(f"live view: {name!r} is not a scalar live signal")
            layout[name] = (column, 1)
            self._scalars.append((column, getter))
            column += 1
        self.width = column
        ring_dir = "/dev/shm" if os.path.isdir("/dev/shm") else None
        handle, self._ring_path = tempfile.mkstemp(prefix="wbc-live-", suffix=".ring", dir=ring_dir)
        os.close(handle)
        ring = _ring(self._ring_path, self.capacity, self.width, "w+")
        self._ring = ring
        self._header = ring[0]
        # One view per slot and per slot's array block, built once: the loop indexes nothing.
        self._rows = [ring[1 + i] for i in range(self.capacity)]
        self._blocks = [row[1:arrays_end] for row in self._rows]
        self._sources = sources
        self._written = 0
        self._countdown = 1  # the first cycle is a frame
        self.report: LiveReport | None = None
        #: The live process ended during the run; nothing more is published.
        self.lost = False
        self._process: subprocess.Popen | None = None
        job = LiveJob(
            scene,
            self._ring_path,
            self.capacity,
            self.width,
            layout,
            rate_hz,
            _str(rrd_path),
            host,
            server_memory_limit,
        )
        try:
            self._start(job)
        except BaseException:
            self._cleanup()
            raise

    def _start(self, job: LiveJob) -> None:
        ours, theirs = socket.socketpair()
        with theirs:
            command = [sys.executable, "-m", "wbc.record.live", str(theirs.fileno())]
            self._process = subprocess.Popen(command, pass_fds=(theirs.fileno(),))
        self._connection = Connection(ours.detach())
        self._connection.send(job)
        self.url: str = self._expect("ready", START_TIMEOUT_S)

    @property
    def frames(self) -> int:
        """Frames published so far."""
        return self._written

    def tick(self, t: float) -> None:
        """One loop cycle at time ``t`` (s); every ``stride``-th publishes a frame (module docstring),
        every ``CHECK_EVERY``-th frame after checking that the live process still runs."""
        self._countdown -= 1
        if self._countdown:
            return
        self._countdown = self.stride
        i = self._written
        if i % CHECK_EVERY == 0 and not self.lost and self._process.poll() is not None:
            self._lose(f"the live process ended (status {self._process.returncode})")
        if self.lost:
            return
        slot = i % self.capacity
        row = self._rows[slot]
        row[0] = t
        np.concatenate(self._sources, out=self._blocks[slot])
        for column, getter in self._scalars:
            row[column] = getter()
        self._written = i + 1
        self._header[0] = i + 1

    def _lose(self, why: str) -> None:
        """The live process is gone: say so once, publish nothing more (the session goes on)."""
        self.lost = True
        print(
            f"teleop: warning: live view: {why}; the session goes on without it", file=sys.stderr, flush=True
        )

    def close(self) -> LiveReport | None:
        """Let the live process log the last frames, flush and exit; returns its report (None, with a
        one-line warning on stderr, if it failed: the live view never fails the run). Idempotent."""
        if self._process is None:
            return self.report
        try:
            if not self.lost:
                self._connection.send(None)
                self.report = self._expect("done", START_TIMEOUT_S)
                self._process.wait(timeout=10.0)
        except (LiveViewError, OSError) as error:  # OSError: the socket of a process that died
            ended = self._process.poll()
            why = str(error).removeprefix("live view: ")
            self._lose(f"the live process ended (status {ended})" if ended is not None else why)
        finally:
            self._cleanup()
        return self.report

    def _cleanup(self) -> None:
        process, self._process = self._process, None
        if process is not None and process.poll() is None:
            process.terminate()
            process.wait(timeout=10.0)
        connection = getattr(self, "_connection", None)
        if connection is not None:
            connection.close()
        try:
            os.unlink(self._ring_path)
        except FileNotFoundError:
            pass

    def _expect(self, what: str, timeout: float):
        try:
            if not self._connection.poll(timeout):
                raise LiveViewError(f"the live process sent no {what} within {timeout:.0f} s")
            kind, payload = self._connection.recv()
        except (EOFError, OSError) as error:
            raise LiveViewError(f"the live process ended before sending its {what} ({error!r})") from error
        if kind == "error":
            raise LiveViewError(payload)
        return payload


def _str(path: Path | None) -> str | None:
    return None if path is None else str(path)


# ---------------------------------------------------------------------------------------------- child


def _free_port(host: str) -> int:
    """A TCP port free on ``host`` now (the OS's pick; Rerun is handed the number)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def _dying_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child receive SIGTERM when the thread that started it ends
    (Linux's ``PR_SET_PDEATHSIG``); None elsewhere. The libc call is looked up here, before the fork:
    the forked child, whose parent runs other threads, only calls it."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    return lambda: prctl(1, int(signal.SIGTERM))  # 1: PR_SET_PDEATHSIG


def _serve_web_viewer(host: str, port: int, url: str) -> subprocess.Popen:
    """Serve Rerun's web viewer on ``host:port`` with the ``rerun`` binary of the installed wheel (the
    SDK's own server binds every interface and takes no address); return once it answers."""
    try:
        import rerun_cli
    except ImportError as error:
        raise LiveViewError(f"the live view needs rerun-sdk's rerun binary ({error})") from None
    binary = Path(rerun_cli.__file__).parent / "rerun"
    grpc = unquote(url.split("?url=", 1)[1])
    process = subprocess.Popen(
        [str(binary), "--serve-web", "--bind", host, "--web-viewer-port", str(port), grpc],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=_dying_with_parent(),
    )
    reach = LOOPBACK if host in ("0.0.0.0", "::") else host
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        try:
            socket.create_connection((reach, port), 1.0).close()
            return process
        except OSError:
            if process.poll() is not None or time.monotonic() > deadline:
                process.kill()
                raise LiveViewError(f"the web viewer did not start on {host}:{port}") from None
            time.sleep(0.05)


def _rgba8(rgba: tuple[float, ...]) -> list[int]:
    return [round(255 * max(0.0, min(1.0, c))) for c in rgba]


class _Painter:
    """The child's Rerun side: the static scene once, then one frame per ring row."""

    def __init__(self, job: LiveJob) -> None:
        try:
            import rerun as rr
            import rerun.blueprint as rrb
            import rerun.urdf as rru
        except ImportError as error:
            raise LiveViewError(
                f"the live view needs rerun-sdk ({error}); install it with `pip install wbc-teleop[live]`"
            ) from None
        self.rr = rr
        self.job = job
        scene = job.scene
        grpc_port, web_port = _free_port(job.host), _free_port(job.host)
        self.url = live_url(web_port, grpc_port, job.host)
        # The web viewer first, while this process runs no Rerun threads (its child forks from it).
        self.web = _serve_web_viewer(job.host, web_port, self.url)
        rec = rr.RecordingStream(APPLICATION_ID)
        self.rec = rec
        server = rr.GrpcServerSink(
            bind_ip=job.host, port=grpc_port, server_memory_limit=job.server_memory_limit
        )
        sinks = [server] if job.rrd_path is None else [server, rr.FileSink(job.rrd_path)]
        rec.set_sinks(*sinks, default_blueprint=self._blueprint(rrb))

        rec.log_file_from_path(scene.urdf, static=True)
        rec.flush()
        tree = rru.UrdfTree.from_file_path(scene.urdf)
        joints = {joint.name: joint for joint in tree.joints()}
        missing = [name for name in scene.joint_names if name not in joints]
        if missing:
            raise LiveViewError(f"the URDF {scene.urdf} has no joints {missing}")
        # Each joint's transform at angle θ: the URDF origin (translation p, rotation q₀) then θ about the
        # joint axis a, i.e. quaternion q₀ ⊗ (a·sin(θ/2), cos(θ/2)); q₀ and p are Rerun's own at θ = 0.
        self.joint_origin_xyzw = np.empty((len(scene.joint_names), 4))
        self.joint_translation = np.empty((len(scene.joint_names), 3))
        self.joint_axis = np.empty((len(scene.joint_names), 3))
        self.parent_frames, self.child_frames = [], []
        for i, name in enumerate(scene.joint_names):
            joint = joints[name]
            origin = joint.compute_transform(0.0, clamp=False)
            self.joint_origin_xyzw[i] = origin.quaternion.as_arrow_array().to_numpy(zero_copy_only=False)[0]
            self.joint_translation[i] = origin.translation.as_arrow_array().to_numpy(zero_copy_only=False)[0]
            self.joint_axis[i] = joint.axis
            self.parent_frames.append(joint.parent_link)
            self.child_frames.append(joint.child_link)
        self._colour_links(tree)
        for primitive in scene.primitives:
            self._log_primitive(primitive)
        orange, purple, blue, grey = [255, 140, 0], [170, 80, 255], [70, 150, 255], [160, 160, 160]
        rec.log(
            "/plots/tracking",
            rr.SeriesLines(names=["tool (mm)", "joints, max (mrad)"], colors=[[250, 220, 60], blue]),
            static=True,
        )
        rec.log(
            "/plots/force",
            rr.SeriesLines(
                names=["contact (true)", "sensed/estimated", "to the Touch"], colors=[orange, grey, purple]
            ),
            static=True,
        )
        rec.log(
            "/plots/timing", rr.SeriesLines(names=["controller", "loop"], colors=[blue, grey]), static=True
        )
        self.rotation = np.array(scene.rotation, dtype=float).reshape(3, 3)
        self.force_scale = scene.force_scale if scene.force_scale > 0 else 1.0
        self.frames = 0

    @staticmethod
    def _blueprint(rrb):
        scene = rrb.Spatial3DView(
            origin="/",
            contents=["+ /**", "- /plots/**"],
            name="arm",
            spatial_information=rrb.archetypes.SpatialInformation(target_frame="base_link"),
            eye_controls=rrb.EyeControls3D(
                position=[1.1, -1.0, 0.75], look_target=[0.25, 0.0, 0.15], eye_up=[0.0, 0.0, 1.0]
            ),
        )
        plots = rrb.Vertical(
            rrb.TimeSeriesView(origin="/plots/tracking", name="tracking error"),
            rrb.TimeSeriesView(origin="/plots/force", name="forces (N)"),
            rrb.TimeSeriesView(origin="/plots/timing", name="cycle and loop (µs)"),
        )
        return rrb.Blueprint(rrb.Horizontal(scene, plots, column_shares=[3, 2]), collapse_panels=True)

    def _colour_links(self, tree) -> None:
        """Paint the URDF loader's collision shapes solid in the colours MuJoCo draws them."""
        rr = self.rr
        kinds = {"box": rr.Boxes3D, "cylinder": rr.Cylinders3D, "sphere": rr.Ellipsoids3D}
        for link, rgba in self.job.scene.link_rgba.items():
            for path in tree.get_collision_geometry_paths(link):
                archetype = next((a for kind, a in kinds.items() if f"/{kind}/" in path), None)
                if archetype is not None:
                    self.rec.log(
                        path,
                        archetype.from_fields(colors=[_rgba8(rgba)], fill_mode=rr.components.FillMode.Solid),
                        static=True,
                    )

    def _log_primitive(self, p: Primitive, path: str | None = None, frame=None) -> None:
        """Log ``p`` at ``path`` (default ``/scene/<name>``, static), in ``frame`` (default the base's);
        an object's, given its path and frame, changes with time."""
        rr = self.rr
        colour = [_rgba8(p.rgba)]
        solid = rr.components.FillMode.Solid
        if p.kind == "box":
            shape = rr.Boxes3D(
                centers=[p.pos],
                half_sizes=[p.size[:3]],
                quaternions=[p.quat_xyzw],
                colors=colour,
                fill_mode=solid,
            )
        elif p.kind == "sphere":
            shape = rr.Ellipsoids3D(
                centers=[p.pos], half_sizes=[[p.size[0]] * 3], colors=colour, fill_mode=solid
            )
        elif p.kind == "cylinder":
            shape = rr.Cylinders3D(
                centers=[p.pos],
                radii=[p.size[0]],
                lengths=[2 * p.size[1]],
                quaternions=[p.quat_xyzw],
                colors=colour,
                fill_mode=solid,
            )
        elif p.kind == "capsule":
            # Rerun's capsule runs from its translation along +z; MuJoCo's is centred on its position.
            axis = _quat_matrix(p.quat_xyzw)[:, 2]
            start = np.asarray(p.pos) - p.size[1] * axis
            shape = rr.Capsules3D(
                translations=[start],
                radii=[p.size[0]],
                lengths=[2 * p.size[1]],
                quaternions=[p.quat_xyzw],
                colors=colour,
            )
        else:
            raise LiveViewError(f"scene primitive {p.name!r}: unknown kind {p.kind!r}")
        moving = path is not None
        frame = frame if frame is not None else rr.CoordinateFrame("base_link")
        self.rec.log(path if moving else f"/scene/{p.name}", shape, frame, static=not moving)

    def paint(self, row: np.ndarray) -> None:
        """Log one frame (a copied ring row)."""
        rr, rec = self.rr, self.rec
        layout = self.job.layout

        def value(name: str) -> np.ndarray:
            start, width = layout[name]
            return row[start : start + width]

        t = float(row[0])
        rec.set_time("time", duration=t)
        q = value("q")
        if np.all(np.isfinite(q)):
            half = 0.5 * q[:, None]
            rotation = _quat_multiply(
                self.joint_origin_xyzw, np.hstack([self.joint_axis * np.sin(half), np.cos(half)])
            )
            rec.send_columns(
                "/arm/joints",
                indexes=[rr.TimeColumn("time", duration=[t] * len(q))],
                columns=rr.Transform3D.columns(
                    translation=self.joint_translation,
                    quaternion=rotation,
                    parent_frame=self.parent_frames,
                    child_frame=self.child_frames,
                ),
            )
        frame = rr.CoordinateFrame("base_link")
        target, tool = value("target_pos"), value("ee_pos")
        axes = value("target_rot").reshape(3, 3).T * 0.05  # rows: the target's x, y, z axes, 5 cm
        rec.log(
            "/scene/target",
            rr.Points3D([target], radii=[0.01], colors=[[40, 200, 80]], labels=["target"]),
            frame,
        )
        rec.log(
            "/scene/target/axes",
            rr.Arrows3D(
                origins=[target] * 3, vectors=axes, colors=[[230, 60, 60], [60, 200, 60], [60, 90, 230]]
            ),
            frame,
        )
        rec.log("/scene/tracking_error", rr.LineStrips3D([[tool, target]], colors=[[250, 220, 60]]), frame)
        if self.job.scene.objects and "objects_pos" in layout:
            self._log_objects(
                value("objects_pos").reshape(-1, 3), value("objects_rot").reshape(-1, 3, 3), frame
            )
        contact = value("contact_force")
        reflected = self.rotation @ value("master_force") / self.force_scale
        for path, force, rgb in (
            ("/scene/contact_force", contact, [255, 140, 0]),
            ("/scene/reflected_force", reflected, [170, 80, 255]),
        ):
            vectors = [force * FORCE_ARROW_M_PER_N] if np.all(np.isfinite(force)) else np.zeros((0, 3))
            rec.log(path, rr.Arrows3D(origins=[tool] * len(vectors), vectors=vectors, colors=[rgb]), frame)
        tracking = (1e3 * np.linalg.norm(target - tool), 1e3 * np.max(np.abs(value("q_ref") - q)))
        forces = (
            np.linalg.norm(contact),
            np.linalg.norm(value("wrench_force")),
            np.linalg.norm(value("master_force")),
        )
        rec.log("/plots/tracking", rr.Scalars(tracking))
        rec.log("/plots/force", rr.Scalars(forces))
        rec.log("/plots/timing", rr.Scalars((value("cycle_us")[0], value("loop_us")[0])))
        self.frames += 1

    def _log_objects(self, positions: np.ndarray, rotations: np.ndarray, frame) -> None:
        """The objects at this frame's poses, each as the primitive of its kind."""
        for p, position, rotation in zip(self.job.scene.objects, positions, rotations, strict=True):
            placed = dataclasses.replace(
                p, pos=tuple(float(v) for v in position), quat_xyzw=_matrix_quat(rotation)
            )
            self._log_primitive(placed, path=f"/scene/objects/{p.name}", frame=frame)

    def close(self) -> None:
        self.rec.flush()
        self.web.terminate()
        self.web.wait(timeout=10.0)


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton products a ⊗ b of (n, 4) quaternions stored x, y, z, w."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def _matrix_quat(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3×3 rotation (Shepperd's method: the largest of w, x, y, z first)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4
    return float(x), float(y), float(z), float(w)


def _quat_matrix(xyzw: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = xyzw
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _serve(job: LiveJob, connection: Connection) -> None:
    """The child: start Rerun, report the URL, log every published row until told to stop (or the parent
    is gone), then the rest, and report."""
    try:
        os.nice(10)
        painter = _Painter(job)
        ring = _ring(job.ring_path, job.capacity, job.width, "r")
        connection.send(("ready", painter.url))
        period = 1.0 / job.rate_hz
        done = dropped = 0
        stopping = False
        while True:
            try:
                stopping = stopping or connection.poll()
            except (EOFError, OSError):
                stopping = True
            written = int(ring[0, 0])
            for i in range(done, written):
                if written - i > job.capacity:
                    dropped += 1
                    continue
                row = np.array(ring[1 + i % job.capacity])
                if int(ring[0, 0]) - i > job.capacity:  # reused while it was being copied
                    dropped += 1
                    continue
                painter.paint(row)
            done = max(done, written)
            if stopping:
                break
            time.sleep(period)
        painter.close()
        connection.send(("done", LiveReport(painter.frames, dropped)))
    except BaseException as error:  # noqa: BLE001 — whatever stops the child is reported to the parent
        message = str(error) if isinstance(error, LiveViewError) else traceback.format_exc()
        try:
            connection.send(("error", message))
        except OSError:
            pass
    finally:
        connection.close()


if __name__ == "__main__":  # the child of LiveStream: its end of the socket pair is argv[1]
    from wbc.record import live  # the package's classes, not __main__'s, so pickles resolve

    channel = Connection(int(sys.argv[1]))
    live._serve(channel.recv(), channel)
