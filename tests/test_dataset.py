"""LeRobot v3.0 datasets from recorded runs, read back with pyarrow and PyAV: the layout against the
format's documented fields (LeRobot 0.4.4's ``lerobot/datasets``), schema and dtypes, lengths,
timestamps, episode boundaries, the videos' frame counts and resolution, pictures of the very state
of their row, appending, exporting an MCAP log, discarding the last episode — real MuJoCo runs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from _scenarios import without_plots

from robots.model import load_robot
from sim.render import CameraRig
from sim.scenario import Scenario, load_scenario
from wbc.record.dataset import (
    DEFAULT_SCHEMA,
    QUANTILE_KEYS,
    DatasetError,
    DatasetRequest,
    Schema,
    discard_last_episode,
    episode_rows,
    read_episodes,
    read_tasks,
)
from wbc.runtime.session import run_sim

TELEOP = [sys.executable, "-m", "wbc.cli"]
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
CAMERAS = ("scene", "wrist")

#: Two clutch engagements with free motion (3 s): engaged 0.2–1.2 s and 1.6–2.6 s.
TWO_STROKES = {
    "duration": 3.0,
    "master": {
        "waypoints": [
            {"t": 0.0, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 0},
            {"t": 0.2, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 1.2, "pos_mm": [15, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 1.21, "pos_mm": [15, -20, -60], "rpy_deg": [-30, 0, 0], "buttons": 0},
            {"t": 1.6, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 0},
            {"t": 1.61, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 2.6, "pos_mm": [-15, -30, -50], "rpy_deg": [-30, 0, 0], "buttons": 1},
            {"t": 2.61, "pos_mm": [-15, -30, -50], "rpy_deg": [-30, 0, 0], "buttons": 0},
        ]
    },
}

#: What LeRobot 0.4.4 writes into and reads from info.json (``create_empty_dataset_info``).
INFO_KEYS = {
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
    "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path", "features",
}  # fmt: skip
#: The episodes table's columns LeRobot reads (``LeRobotDatasetMetadata``, ``_query_videos``).
EPISODE_KEYS = {
    "episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index", "data/chunk_index",
    "data/file_index", "meta/episodes/chunk_index", "meta/episodes/file_index",
}  # fmt: skip
VIDEO_INFO_KEYS = {
    "video.height", "video.width", "video.codec", "video.pix_fmt", "video.is_depth_map", "video.fps",
    "video.channels", "has_audio",
}  # fmt: skip


def _decode(path) -> tuple[list[float], tuple[int, int], list[np.ndarray]]:
    """Every frame's timestamp (s), the resolution (h, w) and the pictures."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = list(container.decode(stream))
        size = (stream.height, stream.width)
    return [float(f.pts * f.time_base) for f in frames], size, [f.to_ndarray(format="rgb24") for f in frames]


def _check_layout(root, fps: int, schema: Schema = DEFAULT_SCHEMA) -> dict:
    """The v3.0 layout and info.json's documented fields, the vectors named as ``schema`` says; returns
    info."""
    info = json.loads((root / "meta" / "info.json").read_text())
    assert INFO_KEYS <= set(info)
    assert info["codebase_version"] == "v3.0" and info["fps"] == fps
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert info["splits"] == {"train": f"0:{info['total_episodes']}"}
    features = info["features"]
    state, action = schema.state_names, schema.action_names
    assert features["observation.state"]["names"] == state
    assert features["observation.state"]["shape"] == [len(state)]
    assert features["action"]["names"] == action and features["action"]["shape"] == [len(action)]
    assert info["robot_type"] == schema.robot_type
    assert features["action.tool_target"]["shape"] == [7]
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert features[name]["shape"] == [1]
    for camera in CAMERAS:
        video = features[f"observation.images.{camera}"]
        assert video["dtype"] == "video" and video["names"] == ["height", "width", "channels"]
        assert VIDEO_INFO_KEYS <= set(video["info"]) and video["info"]["video.fps"] == fps
    stats = json.loads((root / "meta" / "stats.json").read_text())
    for name, feature in features.items():
        assert {"min", "max", "mean", "std", "count", *QUANTILE_KEYS} <= set(stats[name]), name
        if feature["dtype"] == "video":
            assert np.array(stats[name]["mean"]).shape == (3, 1, 1)
            assert 0.0 <= np.min(stats[name]["min"]) <= np.max(stats[name]["max"]) <= 1.0
        else:
            assert np.array(stats[name]["mean"]).shape == tuple(feature["shape"])
    assert stats["index"]["count"] == [info["total_frames"]]
    return info


def _check_data(root, info: dict, schema: Schema = DEFAULT_SCHEMA) -> tuple[pa.Table, pa.Table]:
    """Every data file against the episodes table: types, lengths, indices, timestamps, videos."""
    fps = info["fps"]
    episodes = read_episodes(root)
    assert EPISODE_KEYS <= set(episodes.column_names)
    data = pa.concat_tables(
        [pq.read_table(p) for p in sorted((root / "data").glob("chunk-*/file-*.parquet"))]
    )
    types = data.schema
    assert types.field("observation.state").type == pa.list_(pa.float32(), len(schema.state_names))
    assert types.field("action").type == pa.list_(pa.float32(), len(schema.action_names))
    assert types.field("action.tool_target").type == pa.list_(pa.float32(), 7)
    assert types.field("timestamp").type == pa.float32()
    for name in ("frame_index", "episode_index", "index", "task_index"):
        assert types.field(name).type == pa.int64()
    assert data.num_rows == info["total_frames"] == episodes.column("length").to_numpy().sum()
    np.testing.assert_array_equal(data.column("index").to_numpy(), np.arange(data.num_rows))
    decoded = {}
    for episode in episodes.to_pylist():
        a, b = episode["dataset_from_index"], episode["dataset_to_index"]
        rows = data.slice(a, b - a)
        assert b - a == episode["length"]
        assert set(rows.column("episode_index").to_numpy()) == {episode["episode_index"]}
        frame_index = rows.column("frame_index").to_numpy()
        np.testing.assert_array_equal(frame_index, np.arange(b - a))
        timestamps = rows.column("timestamp").to_numpy()
        assert np.all(np.diff(timestamps) > 0)
        np.testing.assert_allclose(timestamps, frame_index / fps, atol=1e-6)
        for camera in CAMERAS:
            key = f"observation.images.{camera}"
            path = root / info["video_path"].format(
                video_key=key,
                chunk_index=episode[f"videos/{key}/chunk_index"],
                file_index=episode[f"videos/{key}/file_index"],
            )
            if path not in decoded:
                decoded[path] = _decode(path)
            times, size, _ = decoded[path]
            assert size == (info["features"][key]["shape"][0], info["features"][key]["shape"][1])
            start, stop = episode[f"videos/{key}/from_timestamp"], episode[f"videos/{key}/to_timestamp"]
            assert stop - start == pytest.approx((b - a) / fps)
            inside = [t for t in times if start - 1e-4 <= t < stop - 1e-4]
            np.testing.assert_allclose(inside, start + timestamps, atol=1e-4)  # LeRobot's tolerance_s
    for path, (times, _, _) in decoded.items():  # every frame of a file belongs to one of its episodes
        file_rows = [e for e in episodes.to_pylist() if path.name.endswith(f"{e['data/file_index']:03d}.mp4")]
        assert len(times) == sum(e["length"] for e in file_rows), path
    return data, episodes


@pytest.mark.slow
def test_a_30_s_session_gives_30_s_times_fps_frames_and_as_many_video_frames(tmp_path):
    """`teleop sim --dataset` of 30 s, one episode for the run: 900 rows at 30 fps (within one frame),
    each camera's video decodes to as many frames at the feature's resolution, features as listed."""
    scenario = tmp_path / "long.json"
    default = Scenario.from_dict({}).to_dict() | {"duration": 30.0}
    scenario.write_text(json.dumps(default))
    root = tmp_path / "dataset"
    done = subprocess.run(
        [*TELEOP, "sim", "--scenario", str(scenario), "--out", str(tmp_path / "run"), "--fast", "--quiet",
         "--dataset", str(root), "--task", "hold the tool still", "--episodes", "run"],
        env=ENV, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    info = _check_layout(root, 30)
    assert abs(info["total_frames"] - 30 * 30) <= 1
    assert info["total_episodes"] == 1 and info["total_tasks"] == 1
    data, episodes = _check_data(root, info)
    for camera in CAMERAS:
        times, size, _ = _decode(root / f"videos/observation.images.{camera}/chunk-000/file-000.mp4")
        assert len(times) == data.num_rows and size == (240, 320)
    assert read_tasks(root) == ["hold the tool still"]
    assert episodes.column("success").to_pylist() == [None]
    state = np.stack(data.column("observation.state").to_numpy(zero_copy_only=False))
    assert np.all(np.isfinite(state[:, :19]))  # joints, velocities, tool pose
    np.testing.assert_allclose(np.linalg.norm(state[:, 15:19], axis=1), 1.0, atol=1e-5)  # unit quaternions


@pytest.fixture(scope="module")
def strokes(tmp_path_factory):
    """The two strokes recorded once (unpaced) into a dataset of clutch episodes, for the tests that
    read it: the run (its outputs in ``run/``) and the dataset's folder. A test that changes the
    dataset works on a copy (:func:`_copy`)."""
    folder = tmp_path_factory.mktemp("strokes")
    root = folder / "dataset"
    request = DatasetRequest(root, "first strokes", episodes="clutch", success=True)
    run = run_sim(Scenario.from_dict(TWO_STROKES), folder / "run", fast=True, progress=False, dataset=request)
    return run, root


def _copy(root: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(root, tmp_path / "dataset"))


def test_clutch_episodes_append_export_and_discard(teleop, strokes, tmp_path):
    """Two clutch strokes are two episodes; a second session (an exported MCAP log) appends in files
    of its own; discard-last removes first that session's only episode (its files go), then the
    first session's last one (its rows dropped, its videos cut to the remaining frames)."""
    run, recorded = strokes
    root = _copy(recorded, tmp_path)
    info = _check_layout(root, 30)
    data, episodes = _check_data(root, info)
    assert info["total_episodes"] == 2
    engaged_s = np.count_nonzero(run.signals["engaged"][:, 0] > 0.5) * 1e-3
    assert abs(info["total_frames"] - engaged_s * 30) <= 2  # one frame per episode at most
    assert episodes.column("success").to_pylist() == [True, True]

    exported = teleop("export", run.paths["log"], "--dataset", root, "--task", "one stroke",
                      "--episodes", "run", "--no-success")  # fmt: skip
    assert exported.returncode == 0, exported.stderr
    info = _check_layout(root, 30)
    data, episodes = _check_data(root, info)
    assert info["total_episodes"] == 3 and read_tasks(root) == ["first strokes", "one stroke"]
    assert episodes.column("data/file_index").to_pylist() == [0, 0, 1]
    assert data.column("task_index").to_numpy()[-1] == 1
    assert episodes.column("success").to_pylist() == [True, True, False]
    assert abs(episodes.column("length").to_pylist()[2] - 3.0 * 30) <= 1

    discarded = teleop("dataset", "discard-last", root)
    assert discarded.returncode == 0 and "discarded episode 2" in discarded.stdout, discarded.stderr
    assert not (root / "data/chunk-000/file-001.parquet").exists()
    assert not (root / "videos/observation.images.wrist/chunk-000/file-001.mp4").exists()
    info = _check_layout(root, 30)
    _check_data(root, info)
    assert info["total_episodes"] == 2

    first_length = episodes.column("length").to_pylist()[0]
    assert discard_last_episode(root) == 1
    info = _check_layout(root, 30)
    data, _ = _check_data(root, info)  # the video files hold exactly the remaining frames
    assert info["total_episodes"] == 1 and info["total_frames"] == first_length == data.num_rows


def test_each_picture_shows_the_state_of_its_row(strokes):
    """Where fresh renderings of two frames' joint positions differ (the arm moved between them), the
    decoded picture of each frame matches the rendering of its own row, not the other's."""
    _, root = strokes
    scenario = Scenario.from_dict(TWO_STROKES)
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    q = np.stack(data.column("observation.state").to_numpy(zero_copy_only=False))[:, :6].astype(float)
    rig = CameraRig(scenario.obstacles)
    try:
        for camera in CAMERAS:
            _, _, pictures = _decode(root / f"videos/observation.images.{camera}/chunk-000/file-000.mp4")
            fresh = {}
            for j in range(len(q)):
                rig.place(q[j])
                fresh[j] = rig.render(camera).astype(float)
            moved = max(fresh, key=lambda j: np.abs(fresh[j] - fresh[0]).mean())  # the most changed view
            changed = np.abs(fresh[0] - fresh[moved]).max(axis=2) > 20  # pixels the motion changed
            assert changed.mean() > 0.002, camera
            for j, other in ((0, moved), (moved, 0)):
                own = np.abs(pictures[j] - fresh[j])[changed].mean()
                elsewhere = np.abs(pictures[j] - fresh[other])[changed].mean()
                assert own < 0.3 * elsewhere, (camera, j, own, elsewhere)
    finally:
        rig.close()


def test_episode_frames_are_sampled_at_the_dataset_rate():
    """At 1 kHz, 30 fps: frame j is the first cycle at or after t₀ + j/30; a stroke shorter than two
    frames is no episode; the run mode is one episode of the whole recording."""
    t = np.arange(3000) * 1e-3
    engaged = (t >= 0.5) & (t < 1.5) | (t >= 2.0) & (t < 2.02)
    clutch = episode_rows(t, engaged, 30, "clutch")
    assert len(clutch) == 1
    np.testing.assert_array_equal(clutch[0], 500 + np.ceil(np.arange(30) * 1000 / 30 - 1e-6).astype(int))
    (whole,) = episode_rows(t, engaged, 30, "run")
    assert len(whole) == 90 and whole[0] == 0 and np.all(t[whole] - np.arange(90) / 30 < 1e-3 + 1e-12)


def test_a_dataset_of_another_rate_or_a_bad_request_is_a_clear_error(teleop, strokes, tmp_path):
    root = _copy(strokes[1], tmp_path)
    info = (root / "meta" / "info.json").read_text()
    scenario = Scenario.from_dict(TWO_STROKES | {"duration": 1.0})
    with pytest.raises(DatasetError, match="the dataset is at 30 fps, this recording at 10"):
        run_sim(scenario, None, fast=True, progress=False, dataset=DatasetRequest(root, "a", "run", fps=10))
    assert (root / "meta" / "info.json").read_text() == info  # refused: nothing appended
    with pytest.raises(DatasetError, match="--task must name the task"):
        DatasetRequest(root, " ")
    done = teleop("sim", "--fast", "--dataset", root)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "teleop: error: --dataset needs --task TEXT (what the operator does in the episodes)"
    ]
    empty = tmp_path / "empty"
    with pytest.raises(DatasetError, match="not a dataset"):
        discard_last_episode(empty)


def test_lerobot_loads_the_dataset(tmp_path):
    """LeRobot's own LeRobotDataset reads what was written (the optional ``lerobot`` extra)."""
    lerobot_dataset = pytest.importorskip(
        "lerobot.datasets.lerobot_dataset", reason="lerobot is not installed (pip install -e '.[lerobot]')"
    )
    root = tmp_path / "dataset"
    run_sim(Scenario.from_dict(TWO_STROKES), None, fast=True, progress=False,
            dataset=DatasetRequest(root, "strokes", episodes="clutch"))  # fmt: skip
    # PyAV decodes (torchcodec, LeRobot's default, needs FFmpeg's shared libraries on the system).
    dataset = lerobot_dataset.LeRobotDataset("local/wbc-teleop", root=root, video_backend="pyav")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert len(dataset) == info["total_frames"] and dataset.num_episodes == 2
    last = dataset[len(dataset) - 1]
    assert tuple(last["observation.images.wrist"].shape) == (3, 240, 320)
    assert tuple(last["observation.state"].shape) == (25,) and last["task"] == "strokes"
    assert int(last["episode_index"]) == 1


@pytest.mark.slow
def test_a_pick_is_recorded_with_the_gripper_by_name(tmp_path):
    """`teleop sim --dataset` of pick_place.json on the A-2085-06's gripper: the action's names end in
    the gripper and the state's in its opening, the layout and the data check as for the ball, and each
    row's gripper entries are the log's command and opening at that row's frame, closed on the cube."""
    scenario = load_scenario(Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "pick_place.json")
    root = tmp_path / "picks"
    request = DatasetRequest(root, "pick the cube", episodes="run")
    signals = run_sim(scenario, None, fast=True, progress=False, dataset=request).signals
    robot = load_robot("a2085_gripper")
    schema = Schema.of(robot.arm)
    assert schema.action_names[-1] == "gripper" and schema.state_names[-1] == "gripper.pos"
    info = _check_layout(root, request.fps, schema)
    data, _ = _check_data(root, info, schema)
    (rows,) = episode_rows(signals["t"][:, 0], signals["engaged"][:, 0] > 0, request.fps, "run")
    action = np.stack(data.column("action").to_numpy(zero_copy_only=False))
    state = np.stack(data.column("observation.state").to_numpy(zero_copy_only=False))
    np.testing.assert_allclose(action[:, -1], signals["gripper"][rows, 0], atol=1e-6)
    np.testing.assert_allclose(state[:, -1], signals["gripper_pos"][rows, 0], atol=1e-6)
    gripper = robot.arm.gripper
    held = action[:, -1] == 1.0
    assert held.any() and np.all(state[held, -1] > gripper.closed_m + 0.015), "closed on the 40 mm cube"


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_teleop_slave_records_its_session_into_a_dataset(tmp_path):
    """`teleop slave --dataset` with a simulated master for 2 s, stopped by SIGINT: its log.mcap, and
    one clutch episode in the dataset as long as the slave was engaged (at 30 fps, within a frame)."""
    import signal

    from _link import wait_until_bound

    from wbc.record.log import read_log

    scenario = tmp_path / "strokes.json"
    scenario.write_text(json.dumps(TWO_STROKES | {"duration": 1.5}))
    port, out, root = _free_port(), tmp_path / "slave", tmp_path / "dataset"
    slave = subprocess.Popen(
        [*TELEOP, "slave", "--listen", f"127.0.0.1:{port}", "--out", str(out), "--scenario", str(scenario),
         "--dataset", str(root), "--task", "one stroke"],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_until_bound(port, slave)  # the slave has built its model and world, and listens
        master = subprocess.run(
            [*TELEOP, "master", "--to", f"127.0.0.1:{port}", "--scenario", str(scenario),
             "--duration", "1.5"],
            env=ENV, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert master.returncode == 0, master.stderr
        slave.send_signal(signal.SIGINT)
        _, stderr = slave.communicate(timeout=300)
    finally:
        if slave.poll() is None:
            slave.kill()
    assert slave.returncode == 0 and "Traceback" not in stderr, stderr
    signals, _ = read_log(out / "log.mcap")
    t = signals["t"][signals["engaged"][:, 0] > 0.5, 0]  # the slave's clock: s since its loop began
    engaged_s = t[-1] - t[0]
    info = _check_layout(root, 30)
    _check_data(root, info)
    assert info["total_episodes"] == 1 and engaged_s > 0.5
    assert info["total_frames"] == int(np.floor(engaged_s * 30 + 1e-6)) + 1
    replayed = subprocess.run([*TELEOP, "replay", str(out / "log.mcap")], env=ENV, capture_output=True,
                              text=True, timeout=120)  # fmt: skip
    assert replayed.returncode == 0, replayed.stderr  # the slave's log re-plots (no master_force in it)
    assert (out / "replay" / "forces.png").stat().st_size > 0


def test_the_run_video_has_one_frame_per_frame_period(tmp_path):
    """`--video` renders only the recorded cycles that begin a frame: 0.5 s at 30 fps are 15 frames."""
    scenario = Scenario.from_dict(TWO_STROKES | {"duration": 0.5})
    with without_plots():
        run = run_sim(scenario, tmp_path, fast=True, progress=False, video=True)
    video = run.paths["video"]
    frames = _decode(video)[0] if video.suffix == ".mp4" else sorted(video.glob("teleop_*.png"))
    assert len(frames) == 15


def test_writing_a_dataset_leaves_every_thread_at_normal_scheduling(tmp_path):
    """The video encoder must not make this process (or the children it spawns next) real-time: an
    encoder that turns its threads SCHED_FIFO (SVT-AV1 run as root does) would preempt a control loop
    on the same machine."""
    import os

    run_sim(Scenario.from_dict(TWO_STROKES | {"duration": 0.5}), None, fast=True, progress=False,
            dataset=DatasetRequest(tmp_path / "dataset", "a", episodes="run"))  # fmt: skip
    policies = {}
    for task in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{task}/stat") as stat:
            policies[task] = int(stat.read().rsplit(")", 1)[1].split()[38])  # field 41: policy
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    real_time = {os.SCHED_FIFO, os.SCHED_RR, 6}  # 6: SCHED_DEADLINE (SCHED_BATCH/IDLE are not real-time)
    assert not set(policies.values()) & real_time, policies
