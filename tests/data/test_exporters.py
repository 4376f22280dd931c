"""Exporters: a demo file written as a LeRobot v3 folder and imported back gives the same arrays."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cnmp_cli.data.exporters import export_demos, export_lerobot
from cnmp_cli.data.exporters.lerobot import import_options
from cnmp_cli.data.format import Channel, Demo, DemoWriter, load_demos
from cnmp_cli.data.importers import import_demos
from cnmp_cli.errors import CnmpError

FPS = 10
SIDE = 8
CHANNELS = [
    Channel("q", 3, "motor"),
    Channel("force", 1, "sensor"),
    Channel("cam", SIDE * SIDE * 3, "image", (SIDE, SIDE, 3)),
    Channel("depth", SIDE * SIDE, "image", (SIDE, SIDE)),  # grayscale: written as RGB, read back gray
    Channel("goal", 2, "param"),
]
SPLITS = ["train", "valid", "train"]


def make_demo(t: np.ndarray, k: int, rng: np.random.Generator) -> Demo:
    """Demo ``k`` on times ``t`` (N,): q (N, 3) and force (N, 1) linear in t, random (N, 8, 8, 3) frames,
    params (2,), actions (N, 2)."""
    q = np.stack([t + k, 2 * t - k, -t], axis=1)
    return Demo(
        "",
        t,
        {
            "q": q.astype(np.float32),
            "force": (0.5 * t[:, None] + k).astype(np.float32),
            "cam": rng.integers(0, 256, (len(t), SIDE, SIDE, 3), dtype=np.uint8),
            "depth": rng.integers(0, 256, (len(t), SIDE, SIDE), dtype=np.uint8),
        },
        params=np.array([k, -0.25 * k], dtype=np.float32),
        actions=np.stack([3 * t, t - k], axis=1).astype(np.float32),
        scene={"room": k},
    )


def write_demos(path: Path, times: list[np.ndarray]) -> Path:
    rng = np.random.default_rng(0)
    with DemoWriter(path, CHANNELS, {"name": "push"}, {"robot_type": "arm"}) as writer:
        for k, t in enumerate(times):
            writer.append(make_demo(t, k, rng), SPLITS[k])
    return path


def regular(n: int) -> np.ndarray:
    return np.arange(n) / FPS


def test_export_then_import_gives_back_the_arrays_params_and_masks(tmp_path):
    source = write_demos(tmp_path / "demos.h5", [regular(6), 1e3 + regular(9), regular(7)])  # one starts late
    (tmp_path / "lerobot").mkdir()  # an empty folder is fine
    folder = export_lerobot(source, tmp_path / "lerobot")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.h5", "lerobot"]  # no temporary left
    info = json.loads((folder / "meta" / "info.json").read_text())
    assert (info["codebase_version"], info["fps"], info["total_episodes"], info["total_frames"]) == (
        "v3.0", FPS, 3, 22
    )  # fmt: skip
    assert info["features"]["observation.q"] == {
        "dtype": "float32",
        "shape": [3],
        "names": ["q_0", "q_1", "q_2"],
    }
    assert info["features"]["observation.cam"]["dtype"] == "video"
    episodes = pq.read_table(folder / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert episodes["length"] == [6, 9, 7] and episodes["dataset_to_index"] == [6, 15, 22]
    assert episodes["videos/observation.cam/from_timestamp"] == [0.0, 0.6, 1.5]
    assert episodes["goal"] == [[0.0, 0.0], [1.0, -0.25], [2.0, -0.5]]
    assert pq.read_table(folder / "meta/tasks.parquet").to_pydict() == {"task_index": [0], "task": ["push"]}
    assert (folder / "videos/observation.cam/chunk-000/file-000.mp4").is_file()

    options = import_options(folder)
    assert options["params"] == ["goal"] and options["image_size"] == SIDE
    back = load_demos(import_demos("lerobot", folder, tmp_path / "back.h5", **options).path)
    original = load_demos(source)
    assert [c.to_json() for c in back.channels] == [c.to_json() for c in original.channels]
    for a, b in zip(original.demos, back.demos, strict=True):
        np.testing.assert_allclose(b.t, a.t, atol=1e-6)  # timestamps are float32 in LeRobot
        for name in ("q", "force", "cam", "depth"):
            np.testing.assert_array_equal(b.obs[name], a.obs[name])  # the video too: lossless
        assert b.obs["cam"].dtype == b.obs["depth"].dtype == np.uint8
        np.testing.assert_array_equal(b.params, a.params)
        np.testing.assert_array_equal(b.actions, a.actions)
    assert back.masks == original.masks  # the importer reads the split back from info.json
    assert back.task["name"] == original.task["name"] == "push"  # and the task: its config applies
    again = load_demos(import_demos("lerobot", folder, tmp_path / "plain.h5").path)  # with no options
    assert [c.to_json() for c in again.channels] == [c.to_json() for c in original.channels]
    assert again.masks == original.masks
    masks = info["cnmp"]["masks"]
    assert masks == {"train": [0, 2], "valid": [1]}
    names = [d.name for d in original.demos]
    assert {k: [names[i] for i in v] for k, v in masks.items()} == original.masks
    assert [d["scene"] for d in info["cnmp"]["demos"]] == [{"room": 0}, {"room": 1}, {"room": 2}]


def test_an_irregular_demo_is_resampled_to_the_median_rate_and_a_regular_one_kept(tmp_path):
    jittered = regular(8) + np.array([0, 0.02, -0.03, 0.01, 0.04, -0.02, 0.03, 0])
    jittered[-1] += 0.005  # lasts 0.705 s: 8 frames at 10 fps
    source = write_demos(tmp_path / "demos.h5", [regular(12), jittered, regular(10)])
    folder = export_demos("lerobot", source, tmp_path / "lerobot")
    info = json.loads((folder / "meta" / "info.json").read_text())
    assert info["fps"] == FPS  # the median step is 0.1 s
    assert [d["resampled"] for d in info["cnmp"]["demos"]] == [False, True, False]
    back = load_demos(import_demos("lerobot", folder, tmp_path / "back.h5", **import_options(folder)).path)
    original = load_demos(source)
    demo = back.demos[1]
    np.testing.assert_allclose(demo.t, regular(8), atol=1e-6)
    expected = make_demo(regular(8), 1, np.random.default_rng(0))  # linear in t: interpolation is exact
    np.testing.assert_allclose(demo.obs["q"], expected.obs["q"], atol=1e-5)
    np.testing.assert_allclose(demo.actions, expected.actions, atol=1e-5)
    nearest = np.abs(jittered[None, :] - regular(8)[:, None]).argmin(axis=1)
    np.testing.assert_array_equal(demo.obs["cam"], original.demos[1].obs["cam"][nearest])
    np.testing.assert_array_equal(back.demos[0].obs["q"], original.demos[0].obs["q"])  # kept as it is

    with pytest.raises(CnmpError, match=r"demo_0 lasts 1\.1 s, less than two frames at 0\.5 fps"):
        export_lerobot(source, tmp_path / "slow", fps=0.5)
    assert not (tmp_path / "slow").exists()


def test_a_non_empty_out_dir_is_refused_and_left_untouched(tmp_path):
    source = write_demos(tmp_path / "demos.h5", [regular(5), regular(6)])
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(CnmpError, match=re.escape(f"{out}: exists and is not an empty folder")):
        export_lerobot(source, out)
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and (out / "notes.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.h5", "taken"]


def test_a_failure_while_writing_leaves_nothing(tmp_path):
    channels = [Channel("q", 1, "motor"), Channel("length", 1, "param")]  # clashes with LeRobot's column
    with DemoWriter(tmp_path / "demos.h5", channels, {"name": "x"}) as writer:
        for _ in range(2):
            writer.append(Demo("", regular(4), {"q": np.zeros((4, 1), np.float32)}, np.ones(1, np.float32)))
    with pytest.raises(CnmpError, match=r"param channel 'length' would clash"):
        export_lerobot(tmp_path / "demos.h5", tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.h5"]
