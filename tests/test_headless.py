"""Rendering on a machine without a display, as a user meets it (issue 19, part 4): ``teleop sim
--dataset`` without ``MUJOCO_GL`` died after the session in a 30-line traceback. The command picks a
headless platform (EGL, then OSMesa) itself, and where none renders says so in one line before the
session starts."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mujoco
import pytest

from sim import headless, render
from wbc.cli import main

TELEOP = [sys.executable, "-m", "wbc.cli"]


@pytest.mark.parametrize(
    ("environ", "libraries", "chosen"),
    [
        ({}, {"EGL", "OSMesa"}, "egl"),
        ({}, {"OSMesa"}, "osmesa"),
        ({}, set(), None),
        ({"MUJOCO_GL": "glfw"}, {"EGL"}, None),  # the user's choice stands
        ({"DISPLAY": ":0"}, {"EGL"}, None),  # a display: GLFW works
        ({"WAYLAND_DISPLAY": "wayland-0"}, {"EGL"}, None),
    ],
)
def test_a_headless_platform_is_chosen_only_when_nothing_else_is(monkeypatch, environ, libraries, chosen):
    monkeypatch.setattr(headless.sys, "platform", "linux")
    monkeypatch.setattr(
        headless.ctypes.util, "find_library", lambda name: name if name in libraries else None
    )
    before = dict(environ)
    assert headless.choose_gl(environ) == chosen
    assert environ == (before | {"MUJOCO_GL": chosen} if chosen else before)


def test_no_working_platform_is_one_line_before_the_session(tmp_path, capsys, monkeypatch):
    def no_context(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded into this process, this most")

    def session_started(*args, **kwargs):
        raise AssertionError("the session was set up")

    monkeypatch.setattr(render.mujoco, "Renderer", no_context)
    monkeypatch.setattr("wbc.runtime.slave_station.MujocoWorld", session_started)
    argv = ["sim", "--fast", "--quiet", "--out", str(tmp_path / "out"), "--dataset", str(tmp_path / "d")]
    assert main([*argv, "--task", "t"]) == 1  # a part missing at run time
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("teleop: error: cannot render offscreen (MUJOCO_GL ")
    assert lines[0].endswith(f"has not been loaded into this process, this most; {headless.INSTALL_HINT}")
    assert not (tmp_path / "d").exists()


def test_a_headless_run_without_mujoco_gl_records_a_dataset(tmp_path):
    """The user's command, on this (display-less) machine, with no MUJOCO_GL in the environment."""
    scenario = tmp_path / "short.json"
    waypoint = {"t": 0.0, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 1}
    scenario.write_text(json.dumps({"duration": 0.4, "master": {"waypoints": [waypoint]}}))
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    root = tmp_path / "dataset"
    done = subprocess.run(
        [*TELEOP, "sim", "--scenario", str(scenario), "--fast", "--quiet", "--out", str(tmp_path / "out"),
         "--dataset", str(root), "--task", "hold", "--episodes", "run"],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["total_frames"] == 12
