"""The files of a LeRobot v3 dataset folder (layout in :mod:`cnmp_cli.data.exporters.lerobot`), written from
a demonstration file's ``Episode`` list with pyarrow (parquet) and PyAV (lossless H.264)."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cnmp_cli.data.exporters.lerobot_episodes import Episode
from cnmp_cli.data.files import inside
from cnmp_cli.data.format import Channel, DemoSet
from cnmp_cli.data.importers.lerobot import ACTION_KEY, DATA_PATH, EPISODE_LOCATION_PREFIXES, VIDEO_PATH
from cnmp_cli.errors import CnmpError

CODEBASE_VERSION = "v3.0"
FEATURE_PREFIX = "observation."
CODEC, PIX_FMT = "libx264rgb", "rgb24"  # H.264 in RGB: no YUV conversion, qp 0 is exact
CODEC_OPTIONS = {"qp": "0", "g": "2"}  # lossless; a keyframe every 2 frames for seeking, as LeRobot does
CHUNKS_SIZE, DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB = 1000, 100, 500  # LeRobot's defaults
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
RESERVED_EPISODE_COLUMNS = ("episode_index", "length", "tasks")
BOOKKEEPING_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def write_dataset(root: Path, demo_set: DemoSet, episodes: list[Episode], fps: float) -> None:
    """The whole LeRobot folder for ``episodes`` (one per demo, in order) under ``root``."""
    streams = [ch for ch in demo_set.channels if ch.role in ("motor", "sensor")]
    images = [ch for ch in demo_set.channels if ch.role == "image"]
    params = [ch for ch in demo_set.channels if ch.role == "param"]
    check_param_names(demo_set, params)
    action_dim = check_actions(demo_set, episodes)
    lengths = np.array([len(e.t) for e in episodes])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    rate = Fraction(fps).limit_denominator(1000)
    features: dict[str, dict] = {}
    columns: dict[str, pa.Array] = {}
    for ch in streams:
        key = FEATURE_PREFIX + ch.name
        names = [ch.name] if ch.dim == 1 else [f"{ch.name}_{i}" for i in range(ch.dim)]
        features[key] = {"dtype": "float32", "shape": [ch.dim], "names": names}
        columns[key] = numeric_column(np.concatenate([e.obs[ch.name] for e in episodes]))
    if action_dim:
        names = [f"{ACTION_KEY}_{i}" for i in range(action_dim)]
        features[ACTION_KEY] = {"dtype": "float32", "shape": [action_dim], "names": names}
        columns[ACTION_KEY] = numeric_column(np.concatenate([e.actions for e in episodes]))
    video_rows: dict[str, pa.Array] = {}
    frames_of: dict[str, np.ndarray] = {}
    for ch in images:
        key = FEATURE_PREFIX + ch.name
        frames = [e.obs[ch.name] for e in episodes]
        shapes = {f.shape[1:] for f in frames}
        if len(shapes) > 1:
            raise CnmpError(
                f"{demo_set.path}: channel {ch.name!r} has frames of shapes {sorted(shapes)}, "
                "expected one shape for a video"
            )
        height, width, _ = shapes.pop()
        features[key] = {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": height, "video.width": width, "video.codec": "h264",
                "video.pix_fmt": "gbrp", "video.is_depth_map": False, "video.fps": float(rate),
                "video.channels": 3, "has_audio": False,
            },
        }  # fmt: skip
        path = inside(root, root / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0))
        write_video(path, frames, rate)
        frames_of[key] = np.concatenate(frames)
        video_rows[f"videos/{key}/chunk_index"] = pa.array(np.zeros(len(episodes), np.int64))
        video_rows[f"videos/{key}/file_index"] = pa.array(np.zeros(len(episodes), np.int64))
        video_rows[f"videos/{key}/from_timestamp"] = pa.array([float(s / rate) for s in starts.tolist()])
        video_rows[f"videos/{key}/to_timestamp"] = pa.array(
            [float((s + n) / rate) for s, n in zip(starts.tolist(), lengths.tolist(), strict=True)]
        )
    episode_index = np.concatenate([np.full(n, i, dtype=np.int64) for i, n in enumerate(lengths)])
    columns["timestamp"] = pa.array(np.concatenate([e.t for e in episodes]).astype(np.float32))
    columns["frame_index"] = pa.array(np.concatenate([np.arange(n, dtype=np.int64) for n in lengths]))
    columns["episode_index"] = pa.array(episode_index)
    columns["index"] = pa.array(np.arange(int(lengths.sum()), dtype=np.int64))
    columns["task_index"] = pa.array(np.zeros(int(lengths.sum()), dtype=np.int64))
    features.update(BOOKKEEPING_FEATURES)
    data_path = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True)
    pq.write_table(pa.table(columns), data_path)
    task = task_text(demo_set)
    write_episodes(root, demo_set, lengths, starts, video_rows, params, task)
    write_tasks(root, task)
    write_stats(root, columns, frames_of)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": demo_set.env_args.get("robot_type"),
        "total_episodes": len(episodes),
        "total_frames": int(lengths.sum()),
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if images else None,
        "features": features,
        "cnmp": cnmp_info(demo_set, episodes),
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))


def numeric_column(values: np.ndarray) -> pa.Array:
    """(N, d) numbers as a float32 column: scalars for d = 1, fixed-size lists of d otherwise."""
    values = np.asarray(values, dtype=np.float32).reshape(len(values), -1)
    if values.shape[1] == 1:
        return pa.array(values[:, 0])
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def check_param_names(demo_set: DemoSet, params: list[Channel]) -> None:
    """Param channels become episode columns: none may be named like one of LeRobot's own."""
    for ch in params:
        if ch.name in RESERVED_EPISODE_COLUMNS or ch.name.startswith(EPISODE_LOCATION_PREFIXES):
            raise CnmpError(
                f"{demo_set.path}: param channel {ch.name!r} would clash with LeRobot's episode column of "
                "that name; rename the channel"
            )


def check_actions(demo_set: DemoSet, episodes: list[Episode]) -> int:
    """The action dim A shared by every demo (0 when none has actions)."""
    dims = [None if e.actions is None else int(np.prod(e.actions.shape[1:])) for e in episodes]
    if all(d is None for d in dims):
        return 0
    for demo, dim in zip(demo_set.demos, dims, strict=True):
        if dim != dims[0]:
            raise CnmpError(
                f"{demo_set.path}: {demo.name} has {actions_text(dim)} but {demo_set.demos[0].name} has "
                f"{actions_text(dims[0])}; LeRobot needs the same features in every episode"
            )
    return int(dims[0])


def actions_text(dim: int | None) -> str:
    return "no actions" if dim is None else f"actions of dim {dim}"


def write_video(path: Path, frames: list[np.ndarray], rate: Fraction) -> None:
    """The (N_e, H, W, 3) uint8 ``frames`` of each episode one after another, frame k at k / ``rate`` s."""
    path.parent.mkdir(parents=True)
    height, width = frames[0].shape[1:3]
    try:
        with av.open(str(path), "w") as container:
            stream = container.add_stream(CODEC, rate=rate, options=CODEC_OPTIONS)
            stream.width, stream.height, stream.pix_fmt = width, height, PIX_FMT
            pts = 0
            for episode in frames:
                for image in episode:
                    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                    frame.pts = pts
                    container.mux(stream.encode(frame))
                    pts += 1
            container.mux(stream.encode())
    except av.FFmpegError as exc:
        raise CnmpError(f"{path}: could not encode the video ({exc})") from exc


def task_text(demo_set: DemoSet) -> str:
    task = demo_set.task
    return str(task.get("description") or task.get("name") or "cnmp demonstration")


def write_episodes(
    root: Path,
    demo_set: DemoSet,
    lengths: np.ndarray,
    starts: np.ndarray,
    video_rows: dict[str, pa.Array],
    params: list[Channel],
    task: str,
) -> None:
    """``meta/episodes``: per demo its locations, length (``lengths``, ``starts`` (E,)), tasks and params."""
    count = len(lengths)
    zeros = pa.array(np.zeros(count, dtype=np.int64))
    columns = {
        "episode_index": pa.array(np.arange(count, dtype=np.int64)),
        "tasks": pa.array([[task]] * count, type=pa.list_(pa.string())),
        "length": pa.array(lengths.astype(np.int64)),
        "data/chunk_index": zeros,
        "data/file_index": zeros,
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array((starts + lengths).astype(np.int64)),
        **video_rows,
        "meta/episodes/chunk_index": zeros,
        "meta/episodes/file_index": zeros,
    }
    first = 0
    for ch in params:
        values = np.stack([d.params[first : first + ch.dim] for d in demo_set.demos])
        columns[ch.name] = numeric_column(values)
        first += ch.dim
    path = root / EPISODES_PATH
    path.parent.mkdir(parents=True)
    pq.write_table(pa.table(columns), path)


def write_tasks(root: Path, task: str) -> None:
    """``meta/tasks.parquet`` as pandas writes it: the task text as the index, and its ``task_index``."""
    pandas = {
        "index_columns": ["task"],
        "column_indexes": [
            {"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
             "metadata": {"encoding": "UTF-8"}}
        ],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }  # fmt: skip
    table = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([task], pa.string())})
    pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(pandas)}), root / TASKS_PATH)


def write_stats(root: Path, columns: dict[str, pa.Array], frames_of: dict[str, np.ndarray]) -> None:
    """``meta/stats.json``: mean/std/min/max and count, (d,) per numeric feature, (3, 1, 1) in [0, 1] per
    video."""
    stats = {}
    for key, column in columns.items():
        values = column.flatten() if pa.types.is_fixed_size_list(column.type) else column
        array = values.to_numpy().astype(np.float64).reshape(len(column), -1)
        stats[key] = summary(array, axis=0)
    for key, frames in frames_of.items():
        pixels = frames.reshape(-1, 3).astype(np.float64) / 255.0
        stats[key] = {
            k: np.reshape(v, (3, 1, 1)).tolist() for k, v in summary(pixels, 0).items() if k != "count"
        }
        stats[key]["count"] = [len(frames)]
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))


def summary(array: np.ndarray, axis: int) -> dict[str, list]:
    return {
        "mean": array.mean(axis=axis).tolist(),
        "std": array.std(axis=axis).tolist(),
        "min": array.min(axis=axis).tolist(),
        "max": array.max(axis=axis).tolist(),
        "count": [len(array)],
    }


def cnmp_info(demo_set: DemoSet, episodes: list[Episode]) -> dict:
    """What LeRobot has no place for: channels and roles, masks (episode indices), demos' names and scenes."""
    index = {d.name: i for i, d in enumerate(demo_set.demos)}
    channels = [
        {**ch.to_json(), "key": ch.name if ch.role == "param" else FEATURE_PREFIX + ch.name}
        for ch in demo_set.channels
    ]
    return {
        "source": str(demo_set.path),
        "task": demo_set.task,
        "env_args": demo_set.env_args,
        "channels": channels,
        "actions": ACTION_KEY if any(e.actions is not None for e in episodes) else None,
        "masks": {key: sorted(index[n] for n in names) for key, names in demo_set.masks.items()},
        "demos": [
            {"name": d.name, "scene": d.scene, "t0": e.t0, "resampled": e.resampled}
            for d, e in zip(demo_set.demos, episodes, strict=True)
        ],
    }
