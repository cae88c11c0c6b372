"""Recorded runs as a LeRobotDataset in its v3.0 layout (``codebase_version`` "v3.0"), written with
pyarrow and PyAV — LeRobot's own light dependencies — so that ``lerobot`` itself is not needed::

    meta/info.json                                   schema, fps, path templates, totals
    meta/stats.json                                  per feature: min, max, mean, std, count, q01…q99
    meta/tasks.parquet                               task string (the pandas index) → task_index
    meta/episodes/chunk-000/file-NNN.parquet         one row per episode: length, tasks, success,
                                                     dataset_from_index/_to_index, data and video
                                                     file indices, video from/to_timestamp, stats/…
    data/chunk-000/file-NNN.parquet                  one row per frame
    videos/observation.images.<camera>/chunk-000/file-NNN.mp4   H.264 (libx264), yuv420p

Each recording session (one ``teleop sim``, ``teleop slave`` or ``teleop export``) appends its
episodes in files of its own (the next file index, as LeRobot does when it resumes a dataset), so an
existing file is never rewritten — except by :func:`discard_last_episode`, which rewrites the last
session's files without its last episode. Either edit holds the dataset's lock (a second one waits)
and lands whole or not at all (:mod:`wbc.record.dataset_edit`); :meth:`DatasetRequest.check` refuses
a recording the dataset could not take before its session starts.

Frames. The 1 kHz recording is sampled at the dataset's ``fps``: frame j of an episode starting at
recorded time t₀ is the first recorded cycle at or after t₀ + j/fps (within one control period of it),
and its ``timestamp`` is j/fps, as LeRobot expects. The pictures are rendered after the run from the
joint positions of those very rows (:class:`sim.render.CameraRig`), so an image always shows the state
of its row; rendering in the 1 kHz loop would cost tens of deadlines per frame (docs/datasets.md).
The runtime hands the cameras in (:class:`Cameras`; ``sim.render.CameraRig`` renders the MuJoCo
scene), so this module needs no simulator.

Features (``names`` in info.json, :class:`Schema`: the arm's): ``observation.state`` — joint positions
(rad) and velocities (rad/s), tool position (m) and orientation quaternion (w, x, y, z), measured wrist
wrench (N, N·m), all base frame, and on an arm with a gripper its opening (``gripper.pos``, one finger's
travel, m); ``action`` — the commanded joint reference ``q_ref`` (rad), and the gripper's command
(``gripper``, 0 open to 1 closed); ``action.tool_target`` —
the retargeted tool target, position and quaternion; ``observation.images.scene`` and
``observation.images.wrist``; and LeRobot's ``timestamp``, ``frame_index``, ``episode_index``,
``index``, ``task_index``. A wrench reading the sensor layer rejected is NaN; the statistics skip it.

Episodes: one per clutch engagement (``clutch``; an engagement shorter than two frames is left out)
or the whole run (``run``); ``success`` (true, false or null: not labelled) is a column of the
episodes table.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Protocol

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from robots.arms.spec import ArmSpec
from robots.errors import ConfigurationError
from robots.model import DEFAULT_ROBOT, arm_facts
from wbc.record.dataset_edit import Staging, edit

CODEBASE_VERSION = "v3.0"
DEFAULT_FPS = 30
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
#: LeRobot's quantiles (``compute_stats.DEFAULT_QUANTILES``) and their keys.
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)
#: Video encoding: LeRobot's options (``encode_video_frames``: yuv420p, a keyframe every 2 frames) with
#: H.264 at libx264's default quality (crf 23) — one of LeRobot's codecs — instead of its default AV1
#: (libsvtav1, crf 30): run as root, SVT-AV1 turns
#: its ~40 encoder threads and the calling thread into SCHED_FIFO priority 99 and leaves them so,
#: which would preempt a control loop on the same machine (and the children the caller spawns
#: inherit it). libx264 leaves scheduling alone (tests/test_dataset.py checks it).
VCODEC, PIX_FMT, GOP, CRF, PRESET = "libx264", "yuv420p", 2, 23, "veryfast"
#: Pixels sampled per picture (a regular grid) for the image quantiles, and the most pictures kept
#: for them (a regular subsample of the episode's: memory stays bounded however long the episode).
IMAGE_QUANTILE_SAMPLES = 2048
IMAGE_QUANTILE_PICTURES = 256
EPISODE_MODES = ("clutch", "run")

_POSE = ["x", "y", "z", "qw", "qx", "qy", "qz"]
TARGET_NAMES = [f"tool_target.{n}" for n in _POSE]


@dataclass(frozen=True)
class Schema:
    """What one arm's vector features are called: its joints' labels, whether it has a gripper, and the
    dataset's ``robot_type``."""

    joints: tuple[str, ...]
    gripper: bool
    robot_type: str

    @classmethod
    def of(cls, arm: ArmSpec) -> Schema:
        """An arm's schema: each joint by its name's first word where those are unique (the A-2085-06's
        ``J1_base`` … are ``J1`` …), else by its whole name."""
        short = tuple(name.split("_")[0] for name in arm.joint_names)
        joints = short if len(set(short)) == len(short) else arm.joint_names
        return cls(joints, arm.gripper is not None, arm.label)

    @property
    def state_names(self) -> list[str]:
        return (
            [f"{j}.pos" for j in self.joints]
            + [f"{j}.vel" for j in self.joints]
            + [f"tool.{n}" for n in _POSE]
            + [f"wrench.{n}" for n in ("fx", "fy", "fz", "mx", "my", "mz")]
            + (["gripper.pos"] if self.gripper else [])
        )

    @property
    def action_names(self) -> list[str]:
        return [f"{j}.pos" for j in self.joints] + (["gripper"] if self.gripper else [])


#: The default arm's schema and names.
DEFAULT_SCHEMA = Schema.of(arm_facts(DEFAULT_ROBOT))
STATE_NAMES = DEFAULT_SCHEMA.state_names
ACTION_NAMES = DEFAULT_SCHEMA.action_names
INDEX_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}


class DatasetError(ConfigurationError):
    """A dataset folder that cannot take this recording (another fps or schema, a broken layout)."""


class Cameras(Protocol):
    """What renders the dataset's pictures: ``names`` of the cameras, the picture size, ``place(q)``
    puts the arm at joint positions q (and, only where the recording has them, ``objects=`` at their
    recorded poses and ``gripper=`` its fingers at their opening), ``render(name)`` returns that
    camera's height × width × 3 uint8 picture of it (valid until the next render)."""

    names: tuple[str, ...]
    width: int
    height: int

    def place(
        self,
        q: np.ndarray,
        objects: tuple[np.ndarray, np.ndarray] | None = None,
        gripper: float | None = None,
    ) -> None: ...

    def render(self, camera: str) -> np.ndarray: ...


def video_key(camera: str) -> str:
    return f"observation.images.{camera}"


def camera_names(features: dict[str, dict]) -> list[str]:
    prefix = video_key("")
    return [key.removeprefix(prefix) for key, ft in features.items() if ft["dtype"] == "video"]


def dataset_features(
    cameras: tuple[str, ...], width: int, height: int, schema: Schema = DEFAULT_SCHEMA
) -> dict[str, dict]:
    """The features of info.json for an arm of ``schema`` (the video ``info`` blocks are added once a
    video exists)."""
    state, action = schema.state_names, schema.action_names
    features: dict[str, dict] = {
        "observation.state": {"dtype": "float32", "shape": [len(state)], "names": state},
        "action": {"dtype": "float32", "shape": [len(action)], "names": action},
        "action.tool_target": {"dtype": "float32", "shape": [len(TARGET_NAMES)], "names": TARGET_NAMES},
    }
    for camera in cameras:
        features[video_key(camera)] = {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
        }
    for name, dtype in INDEX_FEATURES.items():
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    return features


# --------------------------------------------------------------------------- frames and episodes


def episode_rows(t: np.ndarray, engaged: np.ndarray, fps: int, mode: str) -> list[np.ndarray]:
    """The recorded rows of each episode's frames: for an episode spanning rows [a, b), frame j is the
    first row at or after t[a] + j/fps, for every j with t[a] + j/fps ≤ t[b − 1]."""
    if mode not in EPISODE_MODES:
        raise ValueError(f"episodes must be one of {EPISODE_MODES}, got {mode!r}")
    if len(t) == 0:
        return []
    if mode == "run":
        spans = [(0, len(t))]
    else:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], engaged.astype(np.int8), [0]])))
        spans = list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
    episodes = []
    for a, b in spans:
        count = int(np.floor((t[b - 1] - t[a]) * fps + 1e-6)) + 1
        nominal = t[a] + np.arange(count) / fps
        rows = a + np.searchsorted(t[a:b], nominal - 1e-9)
        if count >= 2:
            episodes.append(np.minimum(rows, b - 1))
    return episodes


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of each row-major 3×3 rotation row (sign: w ≥ 0)."""
    import mujoco

    out = np.empty((len(rotations), 4))
    for i, rotation in enumerate(np.asarray(rotations, dtype=float)):
        mujoco.mju_mat2Quat(out[i], rotation)
    out[out[:, 0] < 0] *= -1.0
    return out


def frame_features(
    signals: dict[str, np.ndarray], rows: np.ndarray, schema: Schema = DEFAULT_SCHEMA
) -> dict[str, np.ndarray]:
    """The vector features of the frames at ``rows`` (float32), for an arm of ``schema``."""
    gripper = schema.gripper
    state = np.hstack(
        [
            signals["q"][rows],
            signals["dq"][rows],
            signals["ee_pos"][rows],
            _quaternions(signals["ee_rot"][rows]),
            signals["wrench"][rows],
            *([signals["gripper_pos"][rows]] if gripper else []),
        ]
    )
    action = np.hstack([signals["q_ref"][rows], *([signals["gripper"][rows]] if gripper else [])])
    target = np.hstack([signals["target_pos"][rows], _quaternions(signals["target_rot"][rows])])
    return {
        "observation.state": state.astype(np.float32),
        "action": action.astype(np.float32),
        "action.tool_target": target.astype(np.float32),
    }


# --------------------------------------------------------------------------- statistics


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """min, max, mean, std, count and LeRobot's quantiles of an (n, k) feature, per component; NaN
    entries (a rejected sensor reading) are left out."""
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    stats = {
        "min": np.nanmin(values, axis=0),
        "max": np.nanmax(values, axis=0),
        "mean": np.nanmean(values, axis=0),
        "std": np.nanstd(values, axis=0),
        "count": np.array([len(values)]),
    }
    for key, q in zip(QUANTILE_KEYS, np.nanquantile(values, QUANTILES, axis=0), strict=True):
        stats[key] = q
    return stats


class ImageStats:
    """Per-channel statistics of the pictures of one camera, in [0, 1] and shaped (3, 1, 1) as
    LeRobot's: exact min, max, mean and std over every pixel, quantiles over a regular grid of
    :data:`IMAGE_QUANTILE_SAMPLES` pixels of every ``stride``-th picture, the stride doubling whenever
    more than :data:`IMAGE_QUANTILE_PICTURES` would be kept; ``count`` is the number of pictures."""

    def __init__(self) -> None:
        self.count = 0
        self._sum = np.zeros(3)
        self._sum_sq = np.zeros(3)
        self._min = np.full(3, 255.0)
        self._max = np.zeros(3)
        self._samples: list[np.ndarray] = []
        self._stride = 1
        self._pixels = 0

    def add(self, image: np.ndarray) -> None:
        pixels = image.reshape(-1, 3)
        as_float = pixels.astype(np.float64)
        self._sum += as_float.sum(axis=0)
        self._sum_sq += (as_float**2).sum(axis=0)
        self._min = np.minimum(self._min, pixels.min(axis=0))
        self._max = np.maximum(self._max, pixels.max(axis=0))
        if self.count % self._stride == 0:
            step = max(1, len(pixels) // IMAGE_QUANTILE_SAMPLES)
            self._samples.append(pixels[::step].copy())
            if len(self._samples) > IMAGE_QUANTILE_PICTURES:
                self._samples = self._samples[::2]
                self._stride *= 2
        self.count += 1
        self._pixels = len(pixels)

    def stats(self) -> dict[str, np.ndarray]:
        n = self.count * self._pixels
        mean = self._sum / n
        std = np.sqrt(np.maximum(self._sum_sq / n - mean**2, 0.0))
        samples = np.concatenate(self._samples).astype(np.float64)
        out = {"min": self._min, "max": self._max, "mean": mean, "std": std}
        out = {key: (value / 255.0).reshape(3, 1, 1) for key, value in out.items()}
        for key, q in zip(QUANTILE_KEYS, np.quantile(samples, QUANTILES, axis=0), strict=True):
            out[key] = (q / 255.0).reshape(3, 1, 1)
        out["count"] = np.array([self.count])
        return out


def aggregate_stats(episodes: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """The dataset's statistics from its episodes', combined as LeRobot's ``aggregate_stats``: exact
    min, max, count, count-weighted mean and pooled variance; quantiles count-weighted means of the
    episodes' (an approximation, as LeRobot's)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in episodes[0]:
        parts = [episode[key] for episode in episodes]
        counts = np.array([float(p["count"][0]) for p in parts])
        shape = (-1,) + (1,) * (np.asarray(parts[0]["mean"]).ndim)
        weights = (counts / counts.sum()).reshape(shape)
        means = np.stack([p["mean"] for p in parts])
        mean = (weights * means).sum(axis=0)
        variance = (weights * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(axis=0)
        combined = {
            "min": np.min(np.stack([p["min"] for p in parts]), axis=0),
            "max": np.max(np.stack([p["max"] for p in parts]), axis=0),
            "mean": mean,
            "std": np.sqrt(variance),
            "count": np.array([int(counts.sum())]),
        }
        for q in QUANTILE_KEYS:
            combined[q] = (weights * np.stack([p[q] for p in parts])).sum(axis=0)
        out[key] = combined
    return out


def _stats_json(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    return {key: {name: np.asarray(v).tolist() for name, v in value.items()} for key, value in stats.items()}


# --------------------------------------------------------------------------- the files


def _chunk_file(position: int) -> tuple[int, int]:
    """The (chunk, file) indices of the ``position``-th file (``CHUNKS_SIZE`` files per chunk)."""
    return divmod(position, CHUNKS_SIZE)


def _vector_column(values: np.ndarray) -> pa.Array:
    values = np.ascontiguousarray(values, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet (at ``path``) as pandas writes a DataFrame ``{"task_index": …}`` indexed by the task
    strings (LeRobot reads it with ``pandas.read_parquet``): the index stored as the column
    ``__index_level_0__`` and named in the ``pandas`` schema metadata."""
    pandas_metadata = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "wbc-teleop", "version": "0.1.0"},
        "pandas_version": "2.2.0",
    }  # fmt: skip
    schema = pa.schema(
        [("task_index", pa.int64()), ("__index_level_0__", pa.string())],
        metadata={b"pandas": json.dumps(pandas_metadata).encode()},
    )
    table = pa.table({"task_index": list(range(len(tasks))), "__index_level_0__": tasks}, schema=schema)
    pq.write_table(table, path)


def read_tasks(root: Path) -> list[str]:
    """The task strings in task_index order."""
    path = Path(root) / TASKS_PATH
    if not path.exists():
        return []
    table = pq.read_table(path)
    order = np.argsort(table.column("task_index").to_numpy())
    names = table.column("__index_level_0__").to_pylist()
    return [names[i] for i in order]


def read_episodes(root: Path) -> pa.Table | None:
    """Every episode's row (all episodes files, in order), or None for a dataset without episodes."""
    paths = sorted((Path(root) / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not paths:
        return None
    return pa.concat_tables([pq.read_table(p) for p in paths], promote_options="default")


def _episode_stats(row: dict, features: dict[str, dict]) -> dict[str, dict[str, np.ndarray]]:
    keys = [k for k, ft in features.items() if ft["dtype"] != "string"]
    names = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)
    return {k: {n: np.asarray(row[f"stats/{k}/{n}"]) for n in names} for k in keys}


def _stage_meta(root: Path, info: dict, rows: list[dict], total_tasks: int, staging: Staging) -> None:
    """stats.json, then info.json (the edit's last file), for the episodes ``rows`` the dataset holds
    once the edit is committed."""
    info["total_episodes"] = len(rows)
    info["total_frames"] = int(sum(row["length"] for row in rows))
    info["total_tasks"] = total_tasks
    info["splits"] = {"train": f"0:{len(rows)}"} if rows else {}
    stats = aggregate_stats([_episode_stats(row, info["features"]) for row in rows]) if rows else {}
    staging.path(root / "meta" / "stats.json").write_text(json.dumps(_stats_json(stats), indent=4) + "\n")
    staging.path(root / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")


def load_info(root: Path) -> dict:
    path = Path(root) / "meta" / "info.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise DatasetError(f"{root}: not a dataset ({path}: {error})") from None


class VideoWriter:
    """One camera's MP4 (:data:`VCODEC` through PyAV) at ``path``, whatever its name ends in (a staged
    file's does not end in .mp4); frame k at pts k/fps."""

    def __init__(self, path: Path, width: int, height: int, fps: int) -> None:
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._container = av.open(str(path), "w", format="mp4")
        options = {"g": str(GOP), "crf": str(CRF), "preset": str(PRESET)}
        self._stream = self._container.add_stream(VCODEC, rate=fps, options=options)
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, PIX_FMT
        self._time_base = Fraction(1, fps)
        self.frames = 0

    def add(self, image: np.ndarray) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts, frame.time_base = self.frames, self._time_base
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def video_info(path: Path) -> dict:
    """The ``info`` block of a video feature, read from the file (LeRobot's ``get_video_info``)."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {
            "video.height": stream.height,
            "video.width": stream.width,
            "video.codec": stream.codec_context.codec.canonical_name,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(stream.base_rate),
            "video.channels": 3,
            "has_audio": len(container.streams.audio) > 0,
        }


# --------------------------------------------------------------------------- writing a recording


@dataclass(frozen=True)
class DatasetRequest:
    """What ``--dataset DIR`` asks: the folder, the task string, one episode per clutch engagement
    or per run, the success label of the recorded episodes (None: not labelled), the frame rate, the
    picture size (even, for the video) and the recorded arm's :class:`Schema`."""

    root: Path
    task: str
    episodes: str = "clutch"
    success: bool | None = None
    fps: int = DEFAULT_FPS
    width: int = 320
    height: int = 240
    schema: Schema = DEFAULT_SCHEMA

    def __post_init__(self) -> None:
        if not self.task.strip():
            raise DatasetError("--task must name the task (a non-empty string)")
        if self.episodes not in EPISODE_MODES:
            raise DatasetError(f"--episodes must be one of {EPISODE_MODES}, got {self.episodes!r}")
        if not 1 <= self.fps <= 1000:
            raise DatasetError(f"--fps must be within [1, 1000], got {self.fps}")

    def check(self, cameras: tuple[str, ...]) -> dict | None:
        """The dataset's info if it exists and can take a recording of ``cameras`` at this request's
        rate and picture size, None if there is no dataset yet; DatasetError (one line, naming what
        differs) if it cannot. Cheap: run it before a session, so none is recorded only to be refused
        at its end."""
        if not (Path(self.root) / "meta" / "info.json").exists():
            return None
        info = load_info(self.root)
        _check_compatible(info, self, dataset_features(cameras, self.width, self.height, self.schema))
        return info

    def append(self, signals: dict[str, np.ndarray], cameras: Cameras) -> Path:
        """Append the recorded run (module docstring) and return the dataset folder."""
        return append_recording(self, signals, cameras)


def _check_compatible(info: dict, request: DatasetRequest, features: dict) -> None:
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise DatasetError(
            f"{request.root}: a dataset of codebase_version {info.get('codebase_version')!r}, "
            f"not {CODEBASE_VERSION}"
        )
    if info.get("fps") != request.fps:
        raise DatasetError(
            f"{request.root}: the dataset is at {info.get('fps')} fps, this recording at {request.fps}"
        )
    theirs = {k: {f: v.get(f) for f in ("dtype", "shape", "names")} for k, v in info["features"].items()}
    ours = {k: {f: v.get(f) for f in ("dtype", "shape", "names")} for k, v in features.items()}
    if theirs != ours:
        different = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise DatasetError(
            f"{request.root}: the dataset's features differ from this recording's: {different}"
        )


def append_recording(request: DatasetRequest, signals: dict[str, np.ndarray], cameras: Cameras) -> Path:
    """Append ``signals`` (the recorder's, ``(n, k)`` each) as episodes of the dataset at
    ``request.root`` (created if missing), pictures from ``cameras``; returns the folder. A recording
    without an episode (nothing engaged) leaves the dataset as it was. The append is one edit
    (:mod:`wbc.record.dataset_edit`): it waits for any other, and fails whole (DatasetWriteError, one
    line) or lands whole."""
    root = Path(request.root)
    if (cameras.width, cameras.height) != (request.width, request.height):
        raise ValueError(
            f"the cameras render {cameras.width}×{cameras.height}, not {request.width}×{request.height}"
        )
    t = np.asarray(signals["t"][:, 0])
    engaged = np.asarray(signals["engaged"][:, 0]) > 0.5
    episodes = episode_rows(t, engaged, request.fps, request.episodes)
    if not episodes:
        request.check(cameras.names)
        return root
    with edit(root, "append the recording") as staging:
        _stage_append(request, signals, cameras, episodes, staging)
    return root


def _new_info(request: DatasetRequest, features: dict) -> dict:
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": request.schema.robot_type,
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": request.fps,
        "splits": {},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
    }


def _stage_append(
    request: DatasetRequest,
    signals: dict[str, np.ndarray],
    cameras: Cameras,
    episodes: list[np.ndarray],
    staging: Staging,
) -> None:
    """Write the episodes' files into ``staging``, under the dataset's lock: the dataset as it is now
    decides the next file index (module docstring)."""
    root = Path(request.root)
    info = request.check(cameras.names)
    if info is None:
        info = _new_info(
            request, dataset_features(cameras.names, request.width, request.height, request.schema)
        )
    features = info["features"]
    previous = read_episodes(root)
    previous_rows = previous.to_pylist() if previous is not None else []
    position = 0
    first_episode, first_index = 0, 0
    if previous_rows:
        last = previous_rows[-1]
        position = last["data/chunk_index"] * CHUNKS_SIZE + last["data/file_index"] + 1
        first_episode, first_index = last["episode_index"] + 1, last["dataset_to_index"]
    chunk, file = _chunk_file(position)
    tasks = read_tasks(root)
    if request.task not in tasks:
        tasks.append(request.task)
    task_index = tasks.index(request.task)

    names = cameras.names
    columns: dict[str, list[np.ndarray]] = {
        name: [] for name in features if features[name]["dtype"] != "video"
    }
    episode_rows_out = []
    index = first_index
    videos: dict[str, VideoWriter] = {}
    try:
        for camera in names:
            path = root / VIDEO_PATH.format(video_key=video_key(camera), chunk_index=chunk, file_index=file)
            videos[camera] = VideoWriter(staging.path(path), request.width, request.height, request.fps)
        for k, rows in enumerate(episodes):
            length = len(rows)
            vectors = frame_features(signals, rows, request.schema)
            frame_index = np.arange(length)
            indices = {
                "timestamp": (frame_index / request.fps).astype(np.float32),
                "frame_index": frame_index.astype(np.int64),
                "episode_index": np.full(length, first_episode + k, dtype=np.int64),
                "index": np.arange(index, index + length, dtype=np.int64),
                "task_index": np.full(length, task_index, dtype=np.int64),
            }
            image_stats = {camera: ImageStats() for camera in names}
            start_frames = {camera: videos[camera].frames for camera in names}
            q = signals["q"]
            poses = (signals["objects_pos"], signals["objects_rot"]) if "objects_pos" in signals else None
            opening = signals.get("gripper_pos")
            for row in rows:
                extra = {}  # an arm without objects or a gripper is placed by its joints alone
                if poses is not None:
                    extra["objects"] = (poses[0][row].reshape(-1, 3), poses[1][row].reshape(-1, 9))
                if opening is not None:
                    extra["gripper"] = float(opening[row, 0])
                cameras.place(q[row], **extra)
                for camera in names:
                    image = cameras.render(camera)
                    videos[camera].add(image)
                    image_stats[camera].add(image)
            stats = {name: feature_stats(values) for name, values in {**vectors, **indices}.items()}
            stats.update({video_key(c): image_stats[c].stats() for c in names})
            for name, values in {**vectors, **indices}.items():
                columns[name].append(values)
            entry = {
                "episode_index": first_episode + k,
                "tasks": [request.task],
                "length": length,
                "success": request.success,
                "data/chunk_index": chunk,
                "data/file_index": file,
                "dataset_from_index": index,
                "dataset_to_index": index + length,
            }
            for camera in names:
                key = video_key(camera)
                entry[f"videos/{key}/chunk_index"] = chunk
                entry[f"videos/{key}/file_index"] = file
                entry[f"videos/{key}/from_timestamp"] = start_frames[camera] / request.fps
                entry[f"videos/{key}/to_timestamp"] = (start_frames[camera] + length) / request.fps
            entry["meta/episodes/chunk_index"] = chunk
            entry["meta/episodes/file_index"] = file
            for name, values in stats.items():
                for stat, value in values.items():
                    entry[f"stats/{name}/{stat}"] = np.asarray(value).tolist()
            episode_rows_out.append(entry)
            index += length
    finally:
        for writer in videos.values():
            writer.close()

    data = {}
    for name, parts in columns.items():
        values = np.concatenate(parts)
        data[name] = _vector_column(values) if values.ndim == 2 else pa.array(values)
    data_path = staging.path(root / DATA_PATH.format(chunk_index=chunk, file_index=file))
    pq.write_table(pa.table(data), data_path, compression="snappy")
    episodes_path = staging.path(root / EPISODES_PATH.format(chunk_index=chunk, file_index=file))
    pq.write_table(pa.Table.from_pylist(episode_rows_out), episodes_path, compression="snappy")
    _write_tasks(staging.path(root / TASKS_PATH), tasks)
    for camera in names:
        key = video_key(camera)
        if "info" not in features[key]:
            features[key]["info"] = video_info(videos[camera].path)
    info["features"] = features
    rows = previous_rows + pq.read_table(episodes_path).to_pylist()
    _stage_meta(root, info, rows, len(tasks), staging)


# --------------------------------------------------------------------------- editing


def _session_files(root: Path, info: dict, chunk: int, file: int) -> list[Path]:
    paths = [root / DATA_PATH.format(chunk_index=chunk, file_index=file)]
    paths.append(root / EPISODES_PATH.format(chunk_index=chunk, file_index=file))
    for camera in camera_names(info["features"]):
        paths.append(
            root / VIDEO_PATH.format(video_key=video_key(camera), chunk_index=chunk, file_index=file)
        )
    return paths


def _trim_video(source_path: Path, target: Path, frames: int, fps: int) -> None:
    """Write the first ``frames`` pictures of a video to ``target`` (decoded and encoded again, as
    LeRobot encodes)."""
    import av

    with av.open(str(source_path)) as source:
        stream = source.streams.video[0]
        writer = VideoWriter(target, stream.width, stream.height, fps)
        try:
            for frame in source.decode(stream):
                if writer.frames >= frames:
                    break
                writer.add(frame.to_ndarray(format="rgb24"))
        finally:
            writer.close()


def discard_last_episode(root: Path) -> int:
    """Remove the dataset's last episode (its frames, pictures, metadata) and return its index; one
    edit (:mod:`wbc.record.dataset_edit`), so it waits for any other and fails whole or lands whole."""
    root = Path(root)
    load_info(root)  # "not a dataset" before a folder is made or locked
    with edit(root, "discard the last episode") as staging:
        return _stage_discard(root, staging)


def _stage_discard(root: Path, staging: Staging) -> int:
    info = load_info(root)
    episodes = read_episodes(root)
    if episodes is None or episodes.num_rows == 0:
        raise DatasetError(f"{root}: the dataset has no episode to discard")
    rows = episodes.to_pylist()
    last = rows[-1]
    chunk, file = last["meta/episodes/chunk_index"], last["meta/episodes/file_index"]
    episodes_path = root / EPISODES_PATH.format(chunk_index=chunk, file_index=file)
    same_file = pq.read_table(episodes_path)
    if same_file.num_rows == 1:  # the session held only this episode: its files go
        for path in _session_files(root, info, chunk, file):
            staging.remove(path)
    else:
        pq.write_table(
            same_file.slice(0, same_file.num_rows - 1), staging.path(episodes_path), compression="snappy"
        )
        data_path = root / DATA_PATH.format(
            chunk_index=last["data/chunk_index"], file_index=last["data/file_index"]
        )
        data = pq.read_table(data_path)
        keep = int(np.count_nonzero(data.column("index").to_numpy() < last["dataset_from_index"]))
        pq.write_table(data.slice(0, keep), staging.path(data_path), compression="snappy")
        for camera in camera_names(info["features"]):
            key = video_key(camera)
            path = root / VIDEO_PATH.format(
                video_key=key,
                chunk_index=last[f"videos/{key}/chunk_index"],
                file_index=last[f"videos/{key}/file_index"],
            )
            frames = int(round(last[f"videos/{key}/from_timestamp"] * info["fps"]))
            _trim_video(path, staging.path(path), frames, info["fps"])
    _stage_meta(root, info, rows[:-1], len(read_tasks(root)), staging)
    return int(last["episode_index"])
