"""The live view (wbc/record/live.py, wbc/runtime/live_view.py): what the stream carries, read back from the
.rrd the live process writes beside its gRPC server, and what a person sees: headless Chromium opens
the address ``teleop sim --live`` prints, and the screenshot must show the arm.

Chromium is Debian's package (the CI installs it, .ci/run); where it is absent the browser test skips
and says so. The web viewer renders through SwiftShader (software WebGL 2), as on any host without a GPU.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

rr = pytest.importorskip("rerun")

from _scenarios import PRESS  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from robots import a2085  # noqa: E402
from robots.model import load_robot  # noqa: E402
from sim.scenario import Scenario, load_scenario  # noqa: E402
from wbc.record.live import LIVE_SIGNALS, LiveScene, LiveStream  # noqa: E402
from wbc.runtime.live_view import LiveOptions  # noqa: E402
from wbc.runtime.session import run_sim  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _columns(path: Path) -> dict[str, dict[str, list]]:
    """Every entity's data columns in the .rrd, and its 'time' timeline in seconds (rows of all its
    chunks, in the order logged)."""
    import pyarrow as pa

    entities: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        columns = entities.setdefault(chunk.entity_path, {})
        for index, name in enumerate(batch.schema.names):
            if name in ("rerun.controls.RowId", "log_time"):
                continue
            column = batch.column(index)
            if name == "time":
                values = [ns * 1e-9 for ns in column.cast(pa.int64()).to_pylist()]
            else:
                values = column.to_pylist()
            columns.setdefault(name, []).extend(values)
    return entities


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """The press scenario's first 5 s (the tool reaches, traces, then presses on the contact block from
    4.2 s), unpaced, streamed live into an .rrd; every frame is kept, the ring holding the whole run.
    Returns the run, the .rrd, the addresses announced and the scenario."""
    out = tmp_path_factory.mktemp("live")
    scenario = dataclasses.replace(Scenario.from_dict(PRESS), duration=5.0)
    urls: list[str] = []
    rrd = out / "live.rrd"
    run = run_sim(
        scenario, None, fast=True, progress=False, live=LiveOptions(rrd_path=rrd, announce=urls.append)
    )
    return run, rrd, urls, scenario


def test_the_stream_carries_the_scene_and_the_run(live_run):
    run, rrd, urls, scenario = live_run
    assert len(urls) == 1 and re.fullmatch(
        r"http://127\.0\.0\.1:\d+/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A\d+%2Fproxy", urls[0]
    )
    entities = _columns(rrd)
    paths = set(entities)
    assert "/arm/joints" in paths
    # The arm's URDF geometry (the loader's collision shapes), the table and the scenario's obstacles.
    assert any(p.startswith("/A-2085-06/collision_geometries/cylinder/link_1") for p in paths)
    assert "/scene/table" in paths
    assert {o.contact for o in scenario.obstacles} == {True, False}  # a contact one and a keep-out one
    for obstacle in scenario.obstacles:
        assert f"/scene/obstacle_{obstacle.name}" in paths
    for path in (
        "/scene/target",
        "/scene/contact_force",
        "/scene/reflected_force",
        "/plots/tracking",
        "/plots/force",
        "/plots/timing",
    ):
        assert path in paths, path
    # 50 Hz of a 1 kHz loop: every 20th cycle, all of them (the ring held the whole run).
    times = entities["/scene/target"]["time"]
    joints = entities["/arm/joints"]
    assert joints["time"] == [t for t in times for _ in a2085.JOINT_NAMES]  # six transforms a frame
    n_cycles = len(run.signals["t"])
    assert len(times) == (n_cycles + 19) // 20
    np.testing.assert_allclose(np.diff(times), 0.02, atol=1e-9)


def test_joint_transforms_match_the_recorded_q(live_run):
    """Each streamed joint transform (Rerun's URDF code: the child link's pose in its parent link's frame)
    equals the same relative pose from Pinocchio's forward kinematics at the q the recorder kept for
    that cycle: two computations from the same URDF agreeing."""
    run, rrd, _, _ = live_run
    entities = _columns(rrd)
    robot = load_robot()
    model, data = robot.model, robot.model.createData()
    recorded_t = run.signals["t"][:, 0]
    q_log = run.signals["q"]
    joints = entities["/arm/joints"]
    children = [a2085.URDF_PATH.read_text().split(f'<joint name="{name}"')[1] for name in a2085.JOINT_NAMES]
    for i, t in enumerate(joints["time"]):
        k = int(np.argmin(np.abs(recorded_t - t)))
        assert abs(recorded_t[k] - t) < 1e-9
        pin.forwardKinematics(model, data, q_log[k])
        pin.updateFramePlacements(model, data)
        parent, child = joints["Transform3D:parent_frame"][i][0], joints["Transform3D:child_frame"][i][0]
        assert f'<child link="{child}"/>' in children[i % 6]  # the rows follow JOINT_NAMES
        expected = data.oMf[model.getFrameId(parent)].actInv(data.oMf[model.getFrameId(child)])
        x, y, z, w = joints["Transform3D:quaternion"][i][0]
        got = pin.Quaternion(w, x, y, z).toRotationMatrix()
        np.testing.assert_allclose(got, expected.rotation, atol=2e-6)
        np.testing.assert_allclose(joints["Transform3D:translation"][i][0], expected.translation, atol=1e-6)
    assert joints["Transform3D:parent_frame"][1] == ["J2_housing"]
    # The arm moved during the run, so the check saw more than one pose.
    assert np.ptp(q_log, axis=0).max() > 0.05


def test_forces_and_errors_are_those_of_the_run(live_run):
    run, rrd, _, _ = live_run
    entities = _columns(rrd)
    recorded_t = run.signals["t"][:, 0]
    tracking, force = entities["/plots/tracking"], entities["/plots/force"]
    assert tracking["time"] == force["time"]
    for t, errors, forces in zip(
        tracking["time"], tracking["Scalars:scalars"], force["Scalars:scalars"], strict=True
    ):
        k = int(np.argmin(np.abs(recorded_t - t)))
        s = run.signals
        assert errors[0] == pytest.approx(1e3 * np.linalg.norm(s["target_pos"][k] - s["ee_pos"][k]), abs=1e-9)
        assert errors[1] == pytest.approx(1e3 * np.max(np.abs(s["q_ref"][k] - s["q"][k])), abs=1e-9)
        assert forces[0] == pytest.approx(np.linalg.norm(s["contact_force"][k]), abs=1e-9)
        assert forces[2] == pytest.approx(np.linalg.norm(s["master_command"][k]), abs=1e-9)
    assert max(f[0] for f in force["Scalars:scalars"]) > 1.0  # the run pressed on something


@pytest.mark.slow
def test_teleop_slave_live_streams_the_arm_it_serves(tmp_path):
    """``teleop slave --live`` (run_slave): with no master the arm holds where it starts, and the
    stream shows it there, one frame every 20 loop cycles; its twin's true contact force, as the run
    records it (the arm touches nothing there: zero), and each loop iteration's work."""
    from wbc.runtime.remote import run_slave

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    scenario = load_scenario(None)
    urls: list[str] = []
    rrd = tmp_path / "live.rrd"
    metrics = run_slave(
        scenario, ("127.0.0.1", port), duration=1.0, live=LiveOptions(rrd_path=rrd, announce=urls.append)
    )
    assert len(urls) == 1 and metrics["packets_received"] == 0
    entities = _columns(rrd)
    times = entities["/scene/target"]["time"]
    assert len(times) == (metrics["cycles"] + 19) // 20 and np.all(np.diff(times) > 0)
    robot = load_robot()
    data = robot.model.createData()
    q0 = np.array(scenario.robot.q0)
    pin.forwardKinematics(robot.model, data, q0)
    pin.updateFramePlacements(robot.model, data)
    joints = entities["/arm/joints"]
    for i in range(len(joints["time"])):
        parent, child = joints["Transform3D:parent_frame"][i][0], joints["Transform3D:child_frame"][i][0]
        expected = data.oMf[robot.model.getFrameId(parent)].actInv(data.oMf[robot.model.getFrameId(child)])
        np.testing.assert_allclose(joints["Transform3D:translation"][i][0], expected.translation, atol=1e-6)
        x, y, z, w = joints["Transform3D:quaternion"][i][0]
        np.testing.assert_allclose(
            pin.Quaternion(w, x, y, z).toRotationMatrix(), expected.rotation, atol=2e-3
        )
    assert all(forces[0] == 0.0 for forces in entities["/plots/force"]["Scalars:scalars"])
    assert all(np.isfinite(timing[1]) for timing in entities["/plots/timing"]["Scalars:scalars"])


def test_without_rerun_the_command_says_so_in_one_line(teleop, tmp_path):
    """A ``rerun`` that fails to import (a stand-in package first on the path of the live process, which
    imports it) stops ``teleop sim --live`` before the session starts, with one line naming the extra to
    install."""
    hidden = tmp_path / "hidden" / "rerun"
    hidden.mkdir(parents=True)
    (hidden / "__init__.py").write_text('raise ImportError("rerun is hidden for this test")\n')
    path = f"{hidden.parent}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
    done = teleop("sim", "--live", "--fast", "--quiet", "--out", tmp_path / "out", env={"PYTHONPATH": path})
    assert done.returncode == 1  # a part missing at run time, not bad input
    assert done.stderr.count("\n") == 1 and "pip install wbc-teleop[live]" in done.stderr, done.stderr
    assert done.stderr.startswith("teleop: error: live view: ")
    assert "simulated teleoperation session" not in done.stdout


def test_missing_signal_is_named_and_nothing_starts():
    scene = LiveScene(urdf=a2085.URDF_PATH, joint_names=a2085.JOINT_NAMES)
    signals = {name: np.zeros(width) for name, width in LIVE_SIGNALS.items() if name != "ee_pos"}
    with pytest.raises(ValueError, match="'ee_pos' is not bound"):
        LiveStream(scene, signals, 1e-3)
    signals["ee_pos"] = np.zeros(4)
    with pytest.raises(ValueError, match="'ee_pos' has 4 values, expected 3"):
        LiveStream(scene, signals, 1e-3)


# ------------------------------------------------------------------------------------------ browser


class Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (fds 3 and 4, NUL-framed JSON)."""

    def __init__(self, binary: str, profile: Path, size: tuple[int, int] = (1400, 900)) -> None:
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def wire() -> None:  # in the child: its fd 3 reads our commands, fd 4 writes its answers
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [
            binary,
            "--headless=new",
            "--no-sandbox",
            "--remote-debugging-pipe",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            f"--window-size={size[0]},{size[1]}",
            "--no-first-run",
            f"--user-data-dir={profile}",
            "about:blank",
        ]
        self._process = subprocess.Popen(
            args, preexec_fn=wire, close_fds=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buffer = b""
        self._id = 0
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self._session = self.call("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})[
            "sessionId"
        ]

    def call(
        self, method: str, params: dict | None = None, page: bool = False, timeout: float = 60.0
    ) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if page:
            message["sessionId"] = self._session
        os.write(self._to_chrome, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" not in self._buffer:
                ready, _, _ = select.select(
                    [self._from_chrome], [], [], max(0.0, deadline - time.monotonic())
                )
                if not ready:
                    raise TimeoutError(f"Chromium did not answer {method} within {timeout} s")
                chunk = os.read(self._from_chrome, 1 << 20)
                if not chunk:
                    raise RuntimeError("Chromium closed its DevTools pipe")
                self._buffer += chunk
            raw, _, self._buffer = self._buffer.partition(b"\0")
            answer = json.loads(raw)
            if answer.get("id") == self._id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer["result"]

    def open(self, url: str) -> None:
        self.call("Page.navigate", {"url": url}, page=True)

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"}, page=True)["data"])

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10.0)
        except (OSError, RuntimeError, TimeoutError):
            pass
        try:
            self._process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        os.close(self._to_chrome)
        os.close(self._from_chrome)


def arm_pixels(png: bytes) -> tuple[int, int]:
    """Pixels of the arm's housings (MuJoCo's red, 0.75 0.2 0.15, shaded: red at least 2.2× green and
    blue) and how many of them lie in the left 3/5 of the page, where the 3D view is."""
    from io import BytesIO

    import matplotlib.image

    image = matplotlib.image.imread(BytesIO(png), format="png")[..., :3]
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    red = (r > 0.3) & (r > 2.2 * g) & (r > 2.2 * b)
    return int(red.sum()), int(red[:, : image.shape[1] * 3 // 5].sum())


@pytest.mark.slow
def test_a_browser_opening_the_printed_address_shows_the_arm(tmp_path):
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    if binary is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install chromium); .ci/run installs it")
    scenario = json.loads((ROOT / "sim" / "scenarios" / "default.json").read_text())
    scenario["duration"] = 120.0  # ended by SIGINT once the screenshot is taken
    scenario_path = tmp_path / "scenario.json"
    scenario_path.write_text(json.dumps(scenario))
    command = [sys.executable, "-m", "wbc.cli", "sim", "--live", "--quiet", "--scenario", str(scenario_path)]
    command += ["--out", str(tmp_path / "out")]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    log = tmp_path / "session.log"
    with open(log, "w") as sink:
        session = subprocess.Popen(command, cwd=ROOT, env=env, stdout=sink, stderr=subprocess.STDOUT)
    browser = None
    try:
        url = None
        deadline = time.monotonic() + 90.0
        while url is None and time.monotonic() < deadline and session.poll() is None:
            time.sleep(0.2)
            match = re.search(r"live view: open (http://\S+)", log.read_text())
            url = match.group(1) if match else None
        assert url is not None, f"teleop sim --live printed no http:// address: {log.read_text()[-2000:]}"
        browser = Chromium(binary, tmp_path / "profile")
        browser.open(url)
        shot, pixels, in_view = b"", 0, 0
        deadline = time.monotonic() + 90.0  # the software-rendered viewer takes 10–30 s to start here
        while time.monotonic() < deadline:
            time.sleep(3.0)
            shot = browser.screenshot()
            pixels, in_view = arm_pixels(shot)
            if pixels >= 1500:
                break
        (tmp_path / "live.png").write_bytes(shot)
        assert pixels >= 1500, (
            f"the page shows {pixels} arm-coloured pixels (screenshot {tmp_path / 'live.png'})"
        )
        assert in_view >= 0.9 * pixels, "the arm is drawn outside the 3D view"
        assert session.poll() is None, "the session ended before the page showed it"
    finally:
        if browser is not None:
            browser.close()
        if session.poll() is None:
            session.send_signal(signal.SIGINT)
        try:
            session.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            session.kill()
            session.wait()
