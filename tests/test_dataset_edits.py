"""Datasets under the edits that used to break them (issue 19, part 3, rows 5, 6, 9): two appends at
once (both must land), a recording the dataset cannot take (refused before its session starts), a
disk that fills up in the middle of an append (one line, the dataset as it was).

Recordings are synthetic and the cameras a stand-in that paints each picture from the joint angle, so
the dataset code runs whole (PyAV encodes, pyarrow writes) without a simulator or OpenGL.
"""

from __future__ import annotations

import errno
import io
import threading
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from robots import a2085
from robots.errors import TeleopError
from wbc.cli import main
from wbc.record import dataset
from wbc.record.dataset import DatasetRequest, append_recording, read_episodes
from wbc.record.log import write_log


class StandInCameras:
    """The :class:`wbc.record.dataset.Cameras` protocol without a renderer; ``on_render(count)`` runs
    before each picture."""

    names = ("scene", "wrist")
    width, height = 320, 240

    def __init__(self, on_render=None) -> None:
        self.on_render = on_render
        self.count = 0
        self._image = np.zeros((self.height, self.width, 3), np.uint8)

    def place(self, q: np.ndarray) -> None:
        self._image[...] = int(100 * abs(q[0])) % 256

    def render(self, camera: str) -> np.ndarray:
        self.count += 1
        if self.on_render is not None:
            self.on_render(self.count)
        return self._image

    def close(self) -> None:
        pass


def recording(strokes: int = 2, seconds: float = 1.5) -> dict[str, np.ndarray]:
    """A 1 kHz recording of ``strokes`` clutch engagements of 0.5 s each, the arm moving slowly."""
    n = int(seconds * 1000)
    t = np.arange(n)[:, None] * 1e-3
    q = a2085.HOME + 0.1 * t * np.ones(6)
    engaged = np.zeros((n, 1))
    for k in range(strokes):
        engaged[100 + 700 * k : 600 + 700 * k] = 1.0
    eye = np.tile(np.eye(3).ravel(), (n, 1))
    position = np.tile([0.4, 0.0, 0.2], (n, 1))
    return {
        "t": t, "q": q, "dq": np.zeros((n, 6)), "q_ref": q.copy(), "ee_pos": position, "ee_rot": eye,
        "target_pos": position.copy(), "target_rot": eye.copy(), "wrench": np.zeros((n, 6)),
        "engaged": engaged,
    }  # fmt: skip


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file of the dataset folder (hidden ones too) and its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def consistent(root: Path) -> dict:
    """The dataset's info after checking that the data rows are the episodes' frames, one data file and
    one video file per camera for each file index the episodes name, and nothing else."""
    info = dataset.load_info(root)
    episodes = read_episodes(root).to_pylist()
    lengths = sum(e["length"] for e in episodes)
    files = sorted({e["data/file_index"] for e in episodes})
    data = [pq.read_table(root / dataset.DATA_PATH.format(chunk_index=0, file_index=f)) for f in files]
    assert sum(table.num_rows for table in data) == lengths == info["total_frames"]
    assert info["total_episodes"] == len(episodes)
    assert [e["episode_index"] for e in episodes] == list(range(len(episodes)))
    videos = sorted(p.name for p in (root / "videos").rglob("*.mp4"))
    assert videos == sorted(f"file-{f:03d}.mp4" for f in files for _ in StandInCameras.names)
    assert not [p for p in root.rglob(".*")], "a staged file was left behind"
    return info


@pytest.fixture
def root(tmp_path) -> Path:
    """A dataset of one earlier session (two episodes, file index 0)."""
    path = tmp_path / "dataset"
    append_recording(DatasetRequest(path, "earlier"), recording(), StandInCameras())
    return path


# ------------------------------------------------------------------------------------------- row 5


class _Stderr(io.StringIO):
    """sys.stderr for the test: sets ``waiting`` when a writer says it waits for another edit."""

    def __init__(self) -> None:
        super().__init__()
        self.waiting = threading.Event()

    def write(self, text: str) -> int:
        if "waiting for another edit" in text:
            self.waiting.set()
        return super().write(text)


def test_two_appends_at_once_both_land_the_second_waiting_in_one_line(root, monkeypatch):
    """Row 5: run A is in the middle of its append (rendering) when run B starts its own. B must not
    pick A's file index: it waits for A (one line), then appends after it — 2 + 2 + 2 episodes, where
    the old code kept 4. The test lets A go on as soon as B is either waiting or rendering too."""
    stderr = _Stderr()
    monkeypatch.setattr("sys.stderr", stderr)
    b_renders, failures = threading.Event(), []

    def run_b() -> None:
        try:
            append_recording(
                DatasetRequest(root, "B"), recording(), StandInCameras(lambda n: b_renders.set())
            )
        except BaseException as error:  # noqa: BLE001 — re-raised in the test's thread
            failures.append(error)

    b = threading.Thread(target=run_b)

    def a_renders(count: int) -> None:
        if count == 1:
            b.start()
            for _ in range(6000):  # until B waits or renders (the bound only stops a broken test)
                if stderr.waiting.wait(0.01) or b_renders.is_set():
                    return
            raise AssertionError("B neither waited nor appended")

    append_recording(DatasetRequest(root, "A"), recording(), StandInCameras(a_renders))
    b.join()
    assert not failures, failures
    info = consistent(root)
    assert info["total_episodes"] == 6 and info["total_tasks"] == 3
    episodes = read_episodes(root).to_pylist()
    assert [e["data/file_index"] for e in episodes] == [0, 0, 1, 1, 2, 2]
    assert [e["tasks"] for e in episodes] == [["earlier"]] * 2 + [["A"]] * 2 + [["B"]] * 2
    waits = [line for line in stderr.getvalue().splitlines() if "waiting" in line]
    assert waits == [f"teleop: waiting for another edit of the dataset {root}"]


# ------------------------------------------------------------------------------------------- row 6


@pytest.mark.parametrize(
    ("argv", "runs"),
    [
        (["slave", "--duration", "0.2"], "wbc.runtime.remote.open_link"),
        (["sim", "--fast", "--quiet"], "wbc.runtime.slave_station.MujocoWorld"),
    ],
    ids=["slave", "sim"],
)
def test_a_recording_the_dataset_cannot_take_is_refused_before_the_session(
    root, tmp_path, capsys, monkeypatch, argv, runs
):
    """Row 6: ``--fps 15`` into a 30 fps dataset ran the whole session and then exited 2, losing it
    without ``--out``. Now it is one line, status 2, before the session is even set up."""

    def session_started(*args, **kwargs):
        raise AssertionError("the session was set up")

    monkeypatch.setattr(runs, session_started)
    before = snapshot(root)
    argv = [*argv, "--out", str(tmp_path / "out"), "--dataset", str(root), "--task", "t", "--fps", "15"]
    assert main(argv) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"teleop: error: {root}: the dataset is at 30 fps, this recording at 15"
    ]
    assert snapshot(root) == before


# ------------------------------------------------------------------------------------------- row 9


def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("where", ["video", "data", "info"])
def test_a_disk_full_in_the_middle_of_an_append_leaves_the_dataset_as_it_was(root, monkeypatch, where):
    """Row 9: the disk fills up while the 20th picture is encoded, while the frames are written, or
    while info.json is: one line (a TeleopError naming the dataset and the cause), and every file of
    the dataset as it was, no staged file left; the next append lands whole."""
    before = snapshot(root)
    with monkeypatch.context() as patch:
        if where == "video":
            add = dataset.VideoWriter.add
            calls = [0]

            def add_until_full(self, image):
                calls[0] += 1
                if calls[0] == 20:
                    _disk_full()
                add(self, image)

            patch.setattr(dataset.VideoWriter, "add", add_until_full)
        elif where == "data":
            write_table = pq.write_table

            def write_until_full(table, path, **kwargs):
                if "data" in Path(path).parts:
                    _disk_full()
                write_table(table, path, **kwargs)

            patch.setattr(dataset.pq, "write_table", write_until_full)
        else:
            write_text = Path.write_text

            def write_text_until_full(self, *args, **kwargs):
                if "info.json" in self.name:
                    _disk_full()
                return write_text(self, *args, **kwargs)

            patch.setattr(Path, "write_text", write_text_until_full)
        with pytest.raises(TeleopError) as failed:
            append_recording(DatasetRequest(root, "lost"), recording(), StandInCameras())
    message = str(failed.value)
    assert "\n" not in message and message.startswith(f"{root}: could not append the recording")
    assert message.endswith("(No space left on device); the dataset is as it was")
    assert snapshot(root) == before
    append_recording(DatasetRequest(root, "next"), recording(), StandInCameras())
    assert consistent(root)["total_episodes"] == 4


def test_a_disk_full_export_is_one_line_status_1(root, tmp_path, capsys, monkeypatch):
    """Through the command line (``teleop export``): one line, status 1 (a failure at run time)."""
    log = tmp_path / "log.mcap"
    write_log(log, recording(), {})
    monkeypatch.setattr("sim.render.CameraRig", lambda obstacles, width, height, **arm: StandInCameras())
    monkeypatch.setattr(dataset.VideoWriter, "add", _disk_full)
    before = snapshot(root)
    assert main(["export", str(log), "--dataset", str(root), "--task", "t"]) == 1
    assert capsys.readouterr().err.splitlines() == [
        f"teleop: error: {root}: could not append the recording (No space left on device); "
        "the dataset is as it was"
    ]
    assert snapshot(root) == before


def test_a_failed_append_of_a_run_names_the_log_it_is_kept_in(root, tmp_path, monkeypatch):
    from wbc.record.outputs import append_to_dataset

    log = tmp_path / "log.mcap"
    write_log(log, recording(), {})
    monkeypatch.setattr("sim.render.CameraRig", lambda obstacles, width, height, **arm: StandInCameras())
    monkeypatch.setattr(dataset.VideoWriter, "add", _disk_full)
    with pytest.raises(TeleopError, match=rf"; the run is kept in {log} \(teleop export {log} --dataset"):
        append_to_dataset(DatasetRequest(root, "t"), recording(), (), log)
