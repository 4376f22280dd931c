"""A LeRobot v3 dataset folder, read with pyarrow and PyAV (not the ``lerobot`` package).

Layout: ``meta/info.json`` (fps, features with dtype and shape, path templates), ``meta/episodes/chunk-*/
file-*.parquet`` (one row per episode: ``episode_index``, ``length``, ``data/chunk_index``,
``data/file_index``, and per video key ``videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp}``),
``data/chunk-*/file-*.parquet`` (one row per frame: ``episode_index``, ``frame_index``, ``timestamp`` and
the features) and ``videos/<key>/chunk-*/file-*.mp4`` (the episodes of a file one after another).

One episode -> one demo on the episode's own timestamps. ``action`` becomes ``Demo.actions``; the other
numeric features are streams, a ``video`` (or ``image``) feature an (N, S, S, 3) uint8 stream with the frame
nearest each timestamp, resized to ``image_size`` S. Episode metadata columns can be params. A folder cnmp
exported (``info["cnmp"]``) gets back its split, each demo's first time, its task's name, and its
grayscale channels as (N, S, S) (written as RGB).
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from PIL import Image

from cnmp_cli.data.importers.resampling import nearest_indices
from cnmp_cli.data.importers.source import RawDemo, ReadOptions, Source
from cnmp_cli.errors import CnmpError

BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
NUMERIC_DTYPES = {
    "float16",
    "float32",
    "float64",
    "int8",
    "int16",
    "int32",
    "int64",
    "uint8",
    "uint16",
    "uint32",
}
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODE_LOCATION_PREFIXES = ("stats/", "videos/", "data/", "meta/", "dataset_")
ACTION_KEY = "action"


def open_lerobot(path: Path, options: ReadOptions) -> Source:
    """A LeRobot v3 folder as a source of its features, one demo per episode."""
    info = read_info(path)
    features: dict[str, dict] = info["features"]
    wanted = options.selected
    numeric, images, videos, skipped = [], [], [], []
    for name, feature in features.items():
        dtype = str(feature.get("dtype"))
        picked = name in wanted if wanted is not None else name not in BOOKKEEPING
        if dtype in NUMERIC_DTYPES and (picked or name == ACTION_KEY):
            numeric.append(name)
        elif dtype in ("image", "video") and picked:
            (images if dtype == "image" else videos).append(name)
        elif picked:
            skipped.append(f"{name} (dtype {dtype}, not numeric, video or image)")
    episodes = read_episodes(path, videos)
    return Source(
        path=path,
        word="feature",
        count=len(episodes),
        demos=read_episode_demos(path, info, episodes, (numeric, images, videos), options.image_size),
        task={  # a folder cnmp exported keeps its task's name (and so its config)
            "name": f"lerobot:{path.name}",
            **info.get("cnmp", {}).get("task", {}),
            "source": str(path),
            "fps": info.get("fps"),
        },
        env_args={"robot_type": info.get("robot_type")},
        actions_key=ACTION_KEY if ACTION_KEY in numeric else None,
        skipped=skipped,
    )


def read_info(path: Path) -> dict:
    """``meta/info.json``, checked for a v3 layout with features and fps."""
    info_path = path / "meta" / "info.json"
    if not info_path.is_file():
        raise CnmpError(f"{info_path}: missing, expected a LeRobot v3 dataset folder (meta/info.json, data/)")
    try:
        info = json.loads(info_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CnmpError(f"{info_path}: not valid JSON ({exc})") from exc
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise CnmpError(
            f"{info_path}: codebase_version {version!r}, expected v3.x (convert older datasets first)"
        )
    if not isinstance(info.get("features"), dict) or not info["features"]:
        raise CnmpError(f"{info_path}: no 'features', expected {{name: {{dtype, shape}}}}")
    if not isinstance(info.get("fps"), int | float) or info["fps"] <= 0:
        raise CnmpError(f"{info_path}: fps {info.get('fps')!r}, expected a positive number")
    return info


def read_episodes(path: Path, videos: list[str]) -> list[dict]:
    """The rows of ``meta/episodes/chunk-*/file-*.parquet`` (stats columns left out), by episode_index."""
    files = sorted((path / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise CnmpError(f"{path}/meta/episodes: no chunk-*/file-*.parquet, expected one row per episode")
    required = ["episode_index", "length", "data/chunk_index", "data/file_index"]
    for key in videos:
        required += [
            f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
        ]
    rows = []
    for file in files:
        names = read_parquet_schema(file).names
        for column in required:
            if column not in names:
                raise CnmpError(f"{file}: missing column {column!r}, expected LeRobot v3 episode metadata")
        table = pq.read_table(file, columns=[n for n in names if not n.startswith("stats/")])
        for column in required:
            kind, is_time = table.schema.field(column).type, column.endswith("timestamp")
            if not (pa.types.is_integer(kind) or (is_time and pa.types.is_floating(kind))):
                raise CnmpError(
                    f"{file}: column {column!r} is {kind}, expected {'numbers' if is_time else 'integers'}"
                )
            if table[column].null_count:
                raise CnmpError(
                    f"{file}: column {column!r} has empty (null) cells, expected a value per episode"
                )
        rows += table.to_pylist()
    return sorted(rows, key=lambda row: row["episode_index"])


def read_parquet_schema(file: Path) -> pa.Schema:
    try:
        return pq.read_schema(file)
    except (pa.ArrowException, OSError) as exc:
        raise CnmpError(f"{file}: not a readable parquet file ({exc})") from exc


def read_episode_demos(
    path: Path,
    info: dict,
    episodes: list[dict],
    keys: tuple[list[str], list[str], list[str]],
    image_size: int,
) -> Iterator[RawDemo]:
    """One demo per episode: ``keys`` = (numeric features, image features, video features) to read."""
    numeric, images, videos = keys
    features = info["features"]
    data_template = info.get("data_path", DATA_PATH)
    video_template = info.get("video_path") or VIDEO_PATH
    columns = ["episode_index", "frame_index", "timestamp", *numeric, *images]
    loaded: dict[Path, pa.Table] = {}  # the last data file read: episodes come in file order
    ours = info.get("cnmp", {})  # a folder cnmp exported: its split, first times and image shapes
    exported = ours.get("masks", {})
    split_of = {
        int(i): key for key, indices in exported.items() if key in ("train", "valid") for i in indices
    }
    first_times = [float(d.get("t0", 0.0)) for d in ours.get("demos", [])]
    shapes = {
        c["key"]: tuple(c["shape"])
        for c in ours.get("channels", [])
        if c.get("role") == "image" and c.get("shape")
    }
    for episode in episodes:
        index = int(episode["episode_index"])
        data_file = path / data_template.format(
            chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
        )
        if data_file not in loaded:
            loaded = {data_file: read_data_file(data_file, columns)}
        table = loaded[data_file]
        table = table.filter(pc.equal(table["episode_index"], index)).sort_by("frame_index")
        if table.num_rows != int(episode["length"]):
            raise CnmpError(
                f"{data_file}: episode {index} has {table.num_rows} rows, "
                f"meta/episodes says length {episode['length']}"
            )
        t = column_values(data_file, table, "timestamp", {"dtype": "float32", "shape": [1]}).reshape(-1)
        streams = {name: column_values(data_file, table, name, features[name]) for name in numeric}
        for name in images:
            streams[name] = decode_images(data_file, table, name, image_size)
        for key in videos:
            video = path / video_template.format(
                video_key=key,
                chunk_index=int(episode[f"videos/{key}/chunk_index"]),
                file_index=int(episode[f"videos/{key}/file_index"]),
            )
            start = float(episode[f"videos/{key}/from_timestamp"])
            fps = float(features[key].get("info", {}).get("video.fps") or info["fps"])
            streams[key] = read_video_frames(video, start + t, image_size, 0.5 / fps, f"episode {index}")
        for key in (k for k in (*images, *videos) if shapes.get(k, (0, 0, 3))[2:] in ((), (1,))):
            side = streams[key].shape[1:3]  # grayscale, written as RGB: one of its equal planes
            streams[key] = streams[key][..., 0].reshape(len(t), *side, *shapes[key][2:])
        yield RawDemo(
            label=f"{path}: episode {index}",
            t=t + (first_times[index] if index < len(first_times) else 0.0),  # LeRobot's start at 0
            streams=streams,
            constants=episode_constants(episode),
            scene={"episode_index": index, "tasks": episode.get("tasks") or []},
            split=split_of.get(index),
        )


def read_data_file(file: Path, columns: list[str]) -> pa.Table:
    """``columns`` of one ``data/`` parquet file."""
    if not file.is_file():
        raise CnmpError(f"{file}: missing, expected the episode's data parquet file")
    names = read_parquet_schema(file).names
    for column in columns:
        if column not in names:
            raise CnmpError(f"{file}: missing column {column!r}, expected it per meta/info.json features")
    return pq.read_table(file, columns=columns)


def column_values(file: Path, table: pa.Table, name: str, feature: dict) -> np.ndarray:
    """A numeric column, (N, prod(shape)) float64: scalars or (nested) lists of ``shape`` numbers per row."""
    column = table[name].combine_chunks()
    size = int(np.prod(feature.get("shape") or [1]))
    expected = f"{size} numbers per row ({feature.get('dtype')} {feature.get('shape')} in meta/info.json)"
    kind = column.type
    values = column
    while (
        pa.types.is_list(values.type)
        or pa.types.is_large_list(values.type)
        or pa.types.is_fixed_size_list(values.type)
    ):
        values = values.flatten()
    if not (pa.types.is_integer(values.type) or pa.types.is_floating(values.type)):
        raise CnmpError(f"{file}: column {name!r} is {kind}, expected {expected}")
    if column.null_count or values.null_count:
        raise CnmpError(f"{file}: column {name!r} has empty (null) cells, expected {expected}")
    if len(values) != size * table.num_rows:
        raise CnmpError(
            f"{file}: column {name!r} has {len(values)} numbers in {table.num_rows} rows, expected {expected}"
        )
    return values.to_numpy(zero_copy_only=False).astype(np.float64).reshape(table.num_rows, size)


def decode_images(file: Path, table: pa.Table, name: str, size: int) -> np.ndarray:
    """An ``image`` feature (structs of encoded ``bytes`` per row) as (N, size, size, 3) uint8."""
    cells = table[name].to_pylist()
    frames = []
    for row, cell in enumerate(cells):
        data = cell.get("bytes") if isinstance(cell, dict) else None
        if not data:
            raise CnmpError(f"{file}: column {name!r} row {row} has no image bytes, expected encoded frames")
        try:
            frames.append(resized(Image.open(io.BytesIO(data)), size))
        except OSError as exc:  # PIL's UnidentifiedImageError among them
            raise CnmpError(f"{file}: column {name!r} row {row} is not a readable image ({exc})") from exc
    return np.stack(frames)


def resized(image: Image.Image, size: int) -> np.ndarray:
    """An image as (size, size, 3) uint8."""
    return np.asarray(image.convert("RGB").resize((size, size), Image.Resampling.BILINEAR), dtype=np.uint8)


def read_video_frames(
    video: Path, times: np.ndarray, size: int, tolerance_s: float, episode: str
) -> np.ndarray:
    """The frames of ``video`` nearest ``times`` (N,) s in the file, as (N, size, size, 3) uint8."""
    if not video.is_file():
        raise CnmpError(f"{video}: missing, expected the video of {episode}")
    stamps, images = [], []
    try:
        with av.open(str(video)) as container:
            stream = container.streams.video[0]
            if times[0] > tolerance_s:
                container.seek(int((times[0] - tolerance_s) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                if frame.time is None or frame.time < times[0] - tolerance_s:
                    continue
                if frame.time > times[-1] + tolerance_s:
                    break
                stamps.append(frame.time)
                images.append(resized(frame.to_image(), size))
    except (av.FFmpegError, IndexError) as exc:
        raise CnmpError(f"{video}: not a readable video ({exc})") from exc
    if not stamps or stamps[-1] < times[-1] - tolerance_s:
        last = f"ends at {stamps[-1]:.3f} s" if stamps else f"has no frames after {times[0]:.3f} s"
        raise CnmpError(
            f"{video}: {last}, shorter than {episode}, which needs frames up to {times[-1]:.3f} s"
        )
    if stamps[0] > times[0] + tolerance_s:
        raise CnmpError(
            f"{video}: first frame at {stamps[0]:.3f} s, but {episode} starts at {times[0]:.3f} s"
        )
    return np.stack(images)[nearest_indices(np.asarray(stamps), times)]


def episode_constants(episode: dict) -> dict:
    """The numeric metadata of an episode row (not the file locations), usable as params."""
    constants = {}
    for key, value in episode.items():
        if key.startswith(EPISODE_LOCATION_PREFIXES) or isinstance(value, bool | str) or value is None:
            continue
        if isinstance(value, int | float) or (
            isinstance(value, list) and value and all(isinstance(v, int | float) for v in value)
        ):
            constants[key] = value
    return constants
