"""Importers: sources written by the real libraries (rosbags, pyarrow, av, h5py) round-trip into demos."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import av
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from cnmp_cli.data.format import load_demos
from cnmp_cli.data.importers import IMPORTERS, import_demos, parse_mapping
from cnmp_cli.errors import CnmpError

BAG_START_NS = 1_700_000_000 * 10**9


@pytest.fixture
def out_dir(tmp_path) -> Path:
    folder = tmp_path / "out"
    folder.mkdir()
    return folder


def assert_fails_cleanly(out_dir: Path, match: str, *args, **kwargs) -> CnmpError:
    """One CnmpError matching ``match``, and nothing left in ``out_dir`` (no file, no temporary)."""
    with pytest.raises(CnmpError, match=match) as err:
        import_demos(*args, out_dir / "demos.h5", **kwargs)
    assert list(out_dir.iterdir()) == []
    return err.value


def assert_masks_hold_a_valid_demo(path: Path) -> None:
    demo_set = load_demos(path)
    names = sorted(d.name for d in demo_set.demos)
    assert sorted(demo_set.masks["train"] + demo_set.masks["valid"]) == names
    assert len(demo_set.masks["valid"]) >= 1


# ---------------------------------------------------------------------------------------------- CSV


def write_csv(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def csv_rows(n: int, goal: float, offset: float = 0.0) -> list[str]:
    return [f"{i * 0.1:.1f},{i + offset},{2 * i + offset},{-i},{goal},{goal + 1}" for i in range(n)]


@pytest.fixture
def csv_folder(tmp_path) -> Path:
    folder = tmp_path / "csv"
    folder.mkdir()
    for k, n in enumerate([5, 7, 6]):
        write_csv(folder / f"run_{k}.csv", "t,pos_0,pos_1,force,goal_0,goal_1", csv_rows(n, goal=k, offset=k))
    return folder


def test_csv_folder_round_trips_grouped_columns_and_a_constant_column_as_param(csv_folder, out_dir):
    report = import_demos("csv", csv_folder, out_dir / "demos.h5", params=["goal"])
    assert report.num_demos == 3
    assert report.rows == [
        ("pos", "pos", "motor", 2),
        ("force", "force", "sensor", 1),
        ("goal", "goal", "param", 2),
    ]
    demo_set = load_demos(report.path)
    assert [c.name for c in demo_set.channels] == ["pos", "force", "goal"]
    for k, demo in enumerate(demo_set.demos):  # files in name order
        n = [5, 7, 6][k]
        np.testing.assert_allclose(demo.t, np.arange(n) * 0.1)
        np.testing.assert_array_equal(demo.obs["pos"], np.stack([np.arange(n) + k, 2 * np.arange(n) + k], 1))
        np.testing.assert_array_equal(demo.obs["force"][:, 0], -np.arange(n))
        np.testing.assert_array_equal(demo.params, [k, k + 1])
        assert demo.scene["file"] == f"run_{k}.csv"
    assert_masks_hold_a_valid_demo(report.path)


@pytest.mark.parametrize(
    ("name", "header", "rows", "match"),
    [
        (
            "text",
            "t,pos_0,pos_1",
            ["0,1,2", "0.1,abc,3"],
            r"bad\.csv: row 3, column 'pos_0': 'abc' is not a number",
        ),
        ("ragged", "t,pos_0,pos_1", ["0,1,2", "0.1,1"], r"bad\.csv: row 3 has 2 cells, expected 3"),
        (
            "time",
            "t,pos_0,pos_1",
            ["0,1,2", "0.2,1,2", "0.1,1,2"],
            r"bad\.csv: row 4, column 't'.*increasing",
        ),
        (
            "nan",
            "t,pos_0,pos_1",
            ["0,1,2", "0.1,nan,2"],
            r"bad\.csv: row 3, column 'pos_0': nan, expected a finite",
        ),
        (
            "columns",
            "t,pos_0,pos_1,extra",
            ["0,1,2,3", "0.1,1,2,3"],
            r"bad\.csv: columns differ.*extra \['extra'\]",
        ),
    ],
)
def test_each_bad_csv_gives_one_error_naming_file_row_and_column(
    tmp_path, out_dir, name, header, rows, match
):
    folder = tmp_path / name
    folder.mkdir()
    write_csv(folder / "a_good.csv", "t,pos_0,pos_1", ["0,1,2", "0.1,2,3"])
    write_csv(folder / "bad.csv", header, rows)
    assert_fails_cleanly(out_dir, match, "csv", folder)


def test_an_empty_folder_is_refused(tmp_path, out_dir):
    (tmp_path / "empty").mkdir()
    assert_fails_cleanly(out_dir, r"empty: no \.csv files", "csv", tmp_path / "empty")


def test_an_existing_output_is_neither_overwritten_nor_removed(csv_folder, out_dir):
    (out_dir / "demos.h5").write_bytes(b"keep me")
    with pytest.raises(CnmpError, match="exists already"):
        import_demos("csv", csv_folder, out_dir / "demos.h5")
    assert (out_dir / "demos.h5").read_bytes() == b"keep me"


# ---------------------------------------------------------------------------------------------- mapping


def test_parse_mapping_reads_channel_and_optional_role():
    assert parse_mapping(["/joint_states=q:motor", "observation.state=state"]) == {
        "/joint_states": ("q", "motor"),
        "observation.state": ("state", None),
    }


@pytest.mark.parametrize(
    ("items", "match"),
    [
        (["/joints"], r"'/joints': expected TOPIC_OR_COLUMN=CHANNEL\[:ROLE\]"),
        (["/joints=Q-1"], "channel 'Q-1' must be lower-case"),
        (["/joints=q:torque"], "role 'torque', expected one of motor, sensor, image, param"),
        (["/a=q", "/b=q"], "channel 'q' is already taken by '/a'"),
    ],
)
def test_parse_mapping_refuses_a_bad_item(items, match):
    with pytest.raises(CnmpError, match=match):
        parse_mapping(items)


def test_importers_cover_the_four_kinds():
    assert set(IMPORTERS) == {"lerobot", "rosbag", "csv", "robomimic"}


# ---------------------------------------------------------------------------------------------- ROS bags


def ros_message(store, kind: str, stamp_ns: int, values: list[float]):
    """A message of ``kind`` built from ``store``'s own classes (ROS 1 or ROS 2 definitions)."""
    types = store.types
    fields = types["std_msgs/msg/Header"].__dataclass_fields__
    header = types["std_msgs/msg/Header"](
        **({"seq": 0} if "seq" in fields else {}),
        stamp=types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id="",
    )
    vector, empty = types["geometry_msgs/msg/Vector3"], np.array([], dtype=np.float64)
    if kind == "joints":
        return types["sensor_msgs/msg/JointState"](
            header=header, name=[f"j{i}" for i in range(len(values))], position=np.array(values),
            velocity=empty, effort=empty,
        )  # fmt: skip
    if kind == "wrench":
        wrench = types["geometry_msgs/msg/Wrench"](force=vector(*values[:3]), torque=vector(*values[3:]))
        return types["geometry_msgs/msg/WrenchStamped"](header=header, wrench=wrench)
    if kind == "pose":
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](*values[:3]),
            orientation=types["geometry_msgs/msg/Quaternion"](*values[3:]),
        )
        return types["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
    if kind == "array":
        layout = types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        return types["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.array(values))
    return types["std_msgs/msg/String"](data="hello")


def write_bag(
    path: Path, storage: str, topics: dict[str, tuple[str, list[tuple[float, list[float]]]]]
) -> Path:
    """A bag of ``topics`` {name: (kind, [(seconds, values)])} written by rosbags in ``storage``."""
    if storage == "ros1":
        store, writer = get_typestore(Stores.ROS1_NOETIC), Ros1Writer(path)
        serialize = store.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        store, writer = get_typestore(Stores.ROS2_HUMBLE), Ros2Writer(path, version=9, storage_plugin=plugin)
        serialize = store.serialize_cdr
    messages = []
    with writer:
        for topic, (kind, samples) in topics.items():
            msgtype = type(ros_message(store, kind, 0, samples[0][1])).__msgtype__
            connection = writer.add_connection(topic, msgtype, typestore=store)
            for seconds, values in samples:
                stamp = BAG_START_NS + round(seconds * 1e9)
                messages.append(
                    (stamp, connection, serialize(ros_message(store, kind, stamp, values), msgtype))
                )
        for stamp, connection, data in sorted(messages, key=lambda m: m[0]):
            writer.write(connection, stamp, data)
    return path


def ramp(start: float, end: float, rate: float, values) -> list[tuple[float, list[float]]]:
    return [(s, values(s)) for s in np.arange(round((end - start) * rate) + 1) / rate + start]


ARM_TOPICS = {
    "/joint_states": ("joints", ramp(0.0, 2.0, 100, lambda s: [s, 2 * s, -s])),
    "/ft_sensor": ("wrench", ramp(0.25, 1.9, 40, lambda s: [3 * s + 1, 0, 0, 0, 0, s])),
    "/ee_pose": ("pose", ramp(0.0, 2.0, 50, lambda s: [s, 0, 0, 0, 0, 0, 1])),
    "/goal": ("array", [(0.0, [0.5, -0.5])]),
    "/chatter": ("string", [(0.1, [])]),
}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap", "ros1"])
def test_bag_streams_at_different_rates_land_on_one_clock_over_their_overlap(tmp_path, out_dir, storage):
    bag = write_bag(tmp_path / ("arm.bag" if storage == "ros1" else "arm"), storage, ARM_TOPICS)
    report = import_demos("rosbag", bag, out_dir / "demos.h5", params=["/goal"], rate_hz=30.0)
    assert report.notes == []  # topics at 40 to 100 Hz, none silent
    assert report.rows == [
        ("/ee_pose", "ee_pose", "motor", 7),
        ("/ft_sensor", "ft_sensor", "sensor", 6),
        ("/joint_states", "joint_states", "motor", 3),
        ("/goal", "goal", "param", 2),
    ]
    assert report.skipped == ["/chatter (std_msgs/msg/String: unsupported message type)"]
    (demo,) = load_demos(report.path).demos
    # the overlap is the wrench's 0.25 .. 1.9 s: 50 samples at 30 Hz, on one clock for every channel
    np.testing.assert_allclose(demo.t, np.arange(50) / 30.0, atol=1e-9)
    seconds = 0.25 + demo.t
    np.testing.assert_allclose(
        demo.obs["joint_states"], np.stack([seconds, 2 * seconds, -seconds], 1), atol=1e-5
    )
    np.testing.assert_allclose(
        demo.obs["ft_sensor"][:, [0, 5]], np.stack([3 * seconds + 1, seconds], 1), atol=1e-5
    )
    np.testing.assert_allclose(demo.obs["ee_pose"][:, [0, 6]], np.stack([seconds, np.ones(50)], 1), atol=1e-5)
    np.testing.assert_array_equal(demo.params, [0.5, -0.5])
    assert demo.scene["start_s"] == pytest.approx(0.25)


def test_bag_with_gaps_splits_into_demos_and_maps_topics(tmp_path, out_dir):
    topics = {
        "/joint_states": ("joints", ramp(0.0, 1.0, 100, lambda s: [s]) + ramp(2.0, 3.0, 100, lambda s: [s])),
        "/cmd": ("array", ramp(0.0, 1.0, 40, lambda s: [5 * s]) + ramp(2.0, 3.0, 40, lambda s: [5 * s])),
    }
    bag = write_bag(tmp_path / "gappy", "mcap", topics)
    mapping = parse_mapping(["/joint_states=q:motor", "/cmd=u:sensor"])
    report = import_demos("rosbag", bag, out_dir / "demos.h5", mapping=mapping, rate_hz=20.0, split_gap_s=0.5)
    assert report.num_demos == 2
    assert report.rows == [("/joint_states", "q", "motor", 1), ("/cmd", "u", "sensor", 1)]
    demos = load_demos(report.path).demos
    for demo, start in zip(demos, [0.0, 2.0], strict=True):
        np.testing.assert_allclose(demo.t, np.arange(21) / 20.0, atol=1e-9)
        np.testing.assert_allclose(demo.obs["q"][:, 0], start + demo.t, atol=1e-5)
        np.testing.assert_allclose(demo.obs["u"][:, 0], 5 * (start + demo.t), atol=1e-5)
    assert_masks_hold_a_valid_demo(report.path)
    assert report.notes == []
    whole = import_demos("rosbag", bag, out_dir / "whole.h5", mapping=mapping, rate_hz=20.0)  # no split
    assert (
        whole.num_demos == 1 and len(whole.notes) == 2
    )  # each topic's silence, told, not interpolated silently
    for note, topic in zip(sorted(whole.notes), ["/cmd", "/joint_states"], strict=True):
        assert (
            note.startswith(f"topic '{topic}' has no message for 1.00 s from 1.00 s")
            and "--split-gap" in note
        )


def test_a_topic_published_once_is_left_out_unless_it_is_a_param_that_holds(tmp_path, out_dir):
    bag = write_bag(tmp_path / "arm", "mcap", ARM_TOPICS)
    report = import_demos("rosbag", bag, out_dir / "demos.h5")
    assert "/goal (one message: too few to resample; it can be a param)" in report.skipped
    assert [row[0] for row in report.rows] == ["/ee_pose", "/ft_sensor", "/joint_states"]
    report.path.unlink()
    changing = r"arm: param topic '/joint_states' changes at 0\.260 s, expected one value per demo"
    assert_fails_cleanly(out_dir, changing, "rosbag", bag, params=["/goal", "/joint_states"])


def test_bag_errors_name_the_topic_the_type_or_the_file(tmp_path, out_dir):
    bag = write_bag(tmp_path / "arm", "sqlite3", ARM_TOPICS)
    mapping = parse_mapping(["/joint_states=q", "/gripper=g"])
    assert_fails_cleanly(out_dir, r"arm: no topic '/gripper' \(from --map", "rosbag", bag, mapping=mapping)
    mapping = parse_mapping(["/joint_states=q", "/chatter=c"])
    unsupported = r"topic '/chatter' has message type std_msgs/msg/String, which is not supported"
    assert_fails_cleanly(out_dir, unsupported, "rosbag", bag, mapping=mapping)
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\nnot really a bag")
    assert_fails_cleanly(
        out_dir, r"broken\.bag: cannot be read as a ROS bag", "rosbag", tmp_path / "broken.bag"
    )
    (tmp_path / "nobag").mkdir()
    assert_fails_cleanly(out_dir, r"nobag: cannot be read as a ROS bag", "rosbag", tmp_path / "nobag")
    chatter = write_bag(tmp_path / "chatter", "mcap", {"/chatter": ARM_TOPICS["/chatter"]})
    only = r"chatter: no topic to resample; supported .* \(skipped: /chatter \(std_msgs/msg/String"
    assert_fails_cleanly(out_dir, only, "rosbag", chatter)


# ---------------------------------------------------------------------------------------------- LeRobot

FPS = 10
LENGTHS = (6, 8, 7)
VIDEO_KEY = "observation.images.cam"


def frame_color(index: int) -> np.ndarray:
    """The solid RGB color of global video frame ``index``: far enough apart to survive encoding."""
    return np.array([10 + 11 * index, 230 - 9 * index, 60], dtype=np.uint8)


def write_video(path: Path, n_frames: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=FPS, options={"crf": "0"})
        stream.width, stream.height, stream.pix_fmt = 48, 32, "yuv420p"
        for i in range(n_frames):
            image = np.broadcast_to(frame_color(i), (32, 48, 3)).copy()
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode())


def png_cells(n_rows: int) -> pa.Array:
    """An ``image`` feature column as LeRobot stores it: {bytes, path} structs of PNG-encoded frames."""
    cells = []
    for i in range(n_rows):
        buffer = io.BytesIO()
        Image.fromarray(np.full((8, 8, 3), i, dtype=np.uint8)).save(buffer, format="PNG")
        cells.append({"bytes": buffer.getvalue(), "path": None})
    return pa.array(cells, type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]))


def write_lerobot(
    root: Path, *, video_frames: int | None = None, state_type: str = "list", png: bool = False
) -> Path:
    """A LeRobot v3 folder: 3 episodes in one data file, one video file and one episodes file."""
    offsets = np.cumsum([0, *LENGTHS])
    episode = np.concatenate([np.full(n, e) for e, n in enumerate(LENGTHS)])
    frame = np.concatenate([np.arange(n) for n in LENGTHS])
    state = np.stack([episode * 10.0 + frame, -frame * 0.5], 1).astype(np.float32)
    action = (state * 2 + 1).astype(np.float32)
    features = {
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "observation.effort": {"dtype": "float32", "shape": [1], "names": None},
        "action": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        VIDEO_KEY: {"dtype": "video", "shape": [32, 48, 3], "names": ["height", "width", "channels"],
                    "info": {"video.fps": FPS, "video.codec": "h264"}},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }  # fmt: skip
    info = {
        "codebase_version": "v3.0", "robot_type": "so100", "fps": FPS, "total_episodes": len(LENGTHS),
        "total_frames": int(offsets[-1]), "chunks_size": 1000, "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    }  # fmt: skip
    if png:
        features["observation.images.wrist"] = {"dtype": "image", "shape": [8, 8, 3], "names": None}
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    state_column = (
        pa.array(list(state), type=pa.list_(pa.float32()))
        if state_type == "list"
        else pa.array([str(s) for s in state], type=pa.string())
    )
    data = pa.table(
        {
            "observation.state": state_column,
            "observation.effort": pa.array(-state[:, 0], type=pa.float32()),
            "action": pa.array(list(action), type=pa.list_(pa.float32())),
            "timestamp": pa.array(frame / FPS, type=pa.float32()),
            "frame_index": pa.array(frame, type=pa.int64()),
            "episode_index": pa.array(episode, type=pa.int64()),
            "index": pa.array(np.arange(len(frame)), type=pa.int64()),
            "task_index": pa.array(np.zeros(len(frame), dtype=np.int64)),
            **({"observation.images.wrist": png_cells(len(frame))} if png else {}),
        }
    )
    pq.write_table(data, root / "data" / "chunk-000" / "file-000.parquet")
    episodes = pa.table(
        {
            "episode_index": pa.array(range(len(LENGTHS)), type=pa.int64()),
            "tasks": pa.array([["push the block"]] * len(LENGTHS), type=pa.list_(pa.string())),
            "length": pa.array(LENGTHS, type=pa.int64()),
            "data/chunk_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
            "data/file_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
            "dataset_from_index": pa.array(offsets[:-1], type=pa.int64()),
            "dataset_to_index": pa.array(offsets[1:], type=pa.int64()),
            f"videos/{VIDEO_KEY}/chunk_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
            f"videos/{VIDEO_KEY}/file_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
            f"videos/{VIDEO_KEY}/from_timestamp": pa.array(offsets[:-1] / FPS, type=pa.float64()),
            f"videos/{VIDEO_KEY}/to_timestamp": pa.array(offsets[1:] / FPS, type=pa.float64()),
            "goal": pa.array([[e, -e] for e in range(len(LENGTHS))], type=pa.list_(pa.float64())),
            "stats/action/mean": pa.array([[0.0, 0.0]] * len(LENGTHS), type=pa.list_(pa.float64())),
        }
    )
    pq.write_table(episodes, root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    write_video(root / "videos" / VIDEO_KEY / "chunk-000" / "file-000.mp4", video_frames or int(offsets[-1]))
    return root


def test_lerobot_episodes_become_demos_with_state_actions_video_frames_and_params(tmp_path, out_dir):
    root = write_lerobot(tmp_path / "lerobot")
    report = import_demos("lerobot", root, out_dir / "demos.h5", params=["goal"], image_size=16)
    assert report.rows == [
        ("observation.state", "state", "motor", 2),
        ("observation.effort", "effort", "sensor", 1),
        (VIDEO_KEY, "images_cam", "image", 16 * 16 * 3),
        ("goal", "goal", "param", 2),
        ("action", "actions", "actions", 2),
    ]
    demo_set = load_demos(report.path)
    assert demo_set.task["fps"] == FPS
    assert len(demo_set.demos) == 3
    first_frame = 0
    for e, (demo, n) in enumerate(zip(demo_set.demos, LENGTHS, strict=True)):
        frame = np.arange(n)
        np.testing.assert_allclose(demo.t, frame / FPS, atol=1e-6)
        state = np.stack([e * 10.0 + frame, -frame * 0.5], 1)
        np.testing.assert_array_equal(demo.obs["state"], state)
        np.testing.assert_array_equal(demo.obs["effort"][:, 0], -state[:, 0])
        np.testing.assert_array_equal(demo.actions, state * 2 + 1)
        np.testing.assert_array_equal(demo.params, [e, -e])
        assert demo.scene["tasks"] == ["push the block"]
        images = demo.obs["images_cam"]
        assert images.shape == (n, 16, 16, 3) and images.dtype == np.uint8
        expected = np.stack([frame_color(first_frame + i) for i in frame])  # picked by from_timestamp + t
        assert np.abs(images.reshape(n, -1, 3).mean(axis=1) - expected).max() < 4
        first_frame += n
    assert_masks_hold_a_valid_demo(report.path)


def test_lerobot_mapping_picks_features_and_keeps_actions(tmp_path, out_dir):
    root = write_lerobot(tmp_path / "lerobot", png=True)
    mapping = parse_mapping(["observation.state=q:motor", "action=u:motor", "observation.images.wrist=wrist"])
    report = import_demos("lerobot", root, out_dir / "demos.h5", mapping=mapping, image_size=4)
    demos = load_demos(report.path).demos
    assert sorted(demos[0].obs) == ["q", "u", "wrist"]
    np.testing.assert_array_equal(demos[0].obs["u"], demos[0].actions)
    assert demos[1].obs["wrist"].shape == (LENGTHS[1], 4, 4, 3)  # PNG cells decoded and resized
    np.testing.assert_array_equal(demos[1].obs["wrist"][:, 0, 0, 0], LENGTHS[0] + np.arange(LENGTHS[1]))


def test_lerobot_errors_name_the_column_the_video_or_the_missing_info(tmp_path, out_dir):
    root = write_lerobot(tmp_path / "strings", state_type="string")
    wrong_type = r"file-000\.parquet: column 'observation\.state' is string, expected 2 numbers"
    assert_fails_cleanly(out_dir, wrong_type, "lerobot", root)
    root = write_lerobot(tmp_path / "short", video_frames=sum(LENGTHS) - 3)
    error = assert_fails_cleanly(
        out_dir, r"file-000\.mp4: ends at 1\.700 s, shorter than episode 2", "lerobot", root
    )
    assert re.search(r"needs frames up to 2\.000 s", str(error))
    root = write_lerobot(tmp_path / "noinfo")
    (root / "meta" / "info.json").unlink()
    assert_fails_cleanly(out_dir, r"noinfo/meta/info\.json: missing", "lerobot", root)


# ---------------------------------------------------------------------------------------------- robomimic


def write_robomimic(path: Path, lengths: list[int], valid: list[int] | None) -> Path:
    """A plain robomimic file: obs/ datasets and actions per demo, masks optional."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift"})
        for i, n in enumerate(lengths):
            group = data.create_group(f"demo_{i}")
            group.attrs["num_samples"] = n
            group.create_dataset(
                "obs/robot0_eef_pos", data=np.full((n, 3), i, dtype=np.float32) + np.arange(n)[:, None]
            )
            group.create_dataset("obs/object", data=np.ones((n, 5), dtype=np.float32) * -i)
            group.create_dataset("obs/agentview_image", data=np.full((n, 8, 8, 3), i, dtype=np.uint8))
            group.create_dataset("actions", data=np.full((n, 7), 0.5 * i, dtype=np.float32))
        if valid is not None:
            names = [f"demo_{i}".encode() for i in range(len(lengths))]
            f.create_dataset("mask/valid", data=np.array([names[i] for i in valid], dtype="S"))
            f.create_dataset(
                "mask/train", data=np.array([n for i, n in enumerate(names) if i not in valid], dtype="S")
            )
    return path


@pytest.mark.parametrize("valid", [[2], None])
def test_robomimic_file_is_copied_with_inferred_channels_and_its_masks(tmp_path, out_dir, valid):
    source = write_robomimic(tmp_path / "lift.hdf5", [4, 6, 5, 3], valid)
    report = import_demos("robomimic", source, out_dir / "demos.h5", rate_hz=20.0)
    original, copied = load_demos(source), load_demos(report.path)
    assert [(c.name, c.role, c.dim) for c in copied.channels] == [
        (c.name, c.role, c.dim) for c in original.channels
    ]
    assert copied.env_args == {"env_name": "Lift"}
    for a, b in zip(original.demos, copied.demos, strict=True):
        np.testing.assert_allclose(b.t, np.arange(a.num_samples) / 20.0)
        for name in a.obs:
            np.testing.assert_array_equal(a.obs[name], b.obs[name])
        np.testing.assert_array_equal(a.actions, b.actions)
    if valid is not None:
        assert copied.masks == {"train": ["demo_0", "demo_1", "demo_3"], "valid": ["demo_2"]}
    assert_masks_hold_a_valid_demo(report.path)


def test_a_test_fraction_masks_test_demos_beside_the_same_valid_ones(csv_folder, out_dir, tmp_path):
    from cnmp_cli.data.importers.common import assign_splits

    report = import_demos("csv", csv_folder, out_dir / "demos.h5", test_fraction=0.34)
    masks = load_demos(report.path).masks
    assert (report.num_valid, report.num_test) == (1, 1)
    assert [len(masks[k]) for k in ("train", "valid", "test")] == [1, 1, 1]
    plain = load_demos(import_demos("csv", csv_folder, tmp_path / "plain.h5").path).masks
    assert masks["valid"] == plain["valid"]  # the valid demos do not depend on the test fraction
    splits = assign_splits(50, 0.2, 3, test_fraction=0.3)
    assert [splits.count(k) for k in ("train", "valid", "test")] == [25, 10, 15]
    assert [i for i, s in enumerate(splits) if s == "valid"] == [
        i for i, s in enumerate(assign_splits(50, 0.2, 3)) if s == "valid"
    ]
    with pytest.raises(CnmpError, match="test_fraction 0.9: expected a number in"):
        import_demos("csv", csv_folder, out_dir / "more.h5", test_fraction=0.9)
