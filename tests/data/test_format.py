"""The HDF5 demonstration format: round trip, robomimic files, each validation error, interrupted writes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from cnmp_cli import Channel, CnmpError, Demo, DemoWriter, load_demos, record

CHANNELS = [
    Channel("pos", 2, "motor"),
    Channel("force", 1, "sensor"),
    Channel("cam", 16, "image", (4, 4)),
    Channel("gamma", 2, "param"),
]


def make_demo(n: int, seed: int) -> Demo:
    rng = np.random.default_rng(seed)
    return Demo(
        "",
        np.linspace(0, 2, n),
        {
            "pos": rng.normal(size=(n, 2)).astype(np.float32),
            "force": rng.normal(size=(n, 1)).astype(np.float32),
            "cam": rng.integers(0, 255, size=(n, 4, 4), dtype=np.uint8),
        },
        params=np.array([seed, 2 * seed], dtype=np.float32),
        actions=rng.normal(size=(n, 3)).astype(np.float32),
    )


def write(path, demos, splits=None):
    with DemoWriter(path, CHANNELS, {"name": "handmade"}) as w:
        for i, d in enumerate(demos):
            w.append(d, (splits or ["train"] * len(demos))[i])
    return path


def test_round_trip_keeps_every_array_channel_mask_and_attr(tmp_path):
    demos = [make_demo(n, s) for s, n in enumerate([10, 12, 7])]
    path = write(tmp_path / "d.h5", demos, ["train", "valid", "train"])
    back = load_demos(path)
    assert back.channels == CHANNELS
    assert back.masks == {"train": ["demo_0", "demo_2"], "valid": ["demo_1"]}
    assert back.task == {"name": "handmade"}
    for a, b in zip(demos, back.demos, strict=True):
        np.testing.assert_array_equal(a.t, b.t)
        for name in ("pos", "force", "cam"):
            np.testing.assert_array_equal(a.obs[name], b.obs[name])
        np.testing.assert_array_equal(a.params, b.params)
        np.testing.assert_array_equal(a.actions, b.actions)
    with h5py.File(path) as f:
        assert f["data"].attrs["total"] == 29
        assert f["data"].attrs["format"] == "cnmp-demos"
        assert f["data/demo_1"].attrs["num_samples"] == 12


def test_plain_robomimic_file_is_read_with_inferred_channels(tmp_path):
    path = tmp_path / "robomimic.h5"
    with h5py.File(path, "w") as f:
        f.create_group("data").attrs["total"] = 11
        for i, n in enumerate([5, 6]):
            g = f.create_group(f"data/demo_{i}")
            g.attrs["num_samples"] = n
            g["obs/robot0_eef_pos"] = np.zeros((n, 3))
            g["obs/agentview_image"] = np.zeros((n, 8, 8, 3), dtype=np.uint8)
            g["actions"] = np.zeros((n, 7))
        f["mask/valid"] = np.array([b"demo_1"])
    demos = load_demos(path)
    roles = {c.name: (c.role, c.dim) for c in demos.channels}
    assert roles == {"robot0_eef_pos": ("motor", 3), "agentview_image": ("image", 192)}
    np.testing.assert_array_equal(demos.demos[1].t, np.arange(6))
    assert demos.split("valid")[0].name == "demo_1"


def set_channel(f, **changes):
    """The third channel (cam, an image) of /data attr channels with ``changes``."""
    channels = json.loads(f["data"].attrs["channels"])
    channels[2] |= changes
    f["data"].attrs["channels"] = json.dumps(channels)


def replace(f, key, group=False, **dataset):
    """``key`` replaced by an empty group or by a dataset made with ``dataset``'s arguments."""
    del f[key]
    if group:
        f.create_group(key)
    else:
        f.create_dataset(key, **({"dtype": np.float32} if "data" not in dataset else {}), **dataset)


def corrupt(path, edit):
    with h5py.File(path, "a") as f:
        edit(f)
    return path


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f.move("data", "other"), "missing group /data"),
        (
            lambda f: (
                f["data/demo_1/obs"].__delitem__("force"),
                f["data/demo_1/obs"].create_dataset("force", data=np.zeros((3, 1))),
            ),
            "demo_1/obs/force: 3 samples",
        ),
        (
            lambda f: f["data/demo_0/obs/pos"].__setitem__((4, 1), np.nan),
            "demo_0/obs/pos: contains NaN or Inf at sample 4",
        ),
        (
            lambda f: f["data/demo_1/obs/force"].__setitem__((2, 0), np.inf),
            "demo_1/obs/force: contains NaN or Inf",
        ),
        (lambda f: f["data/demo_0/t"].__setitem__(5, 0.0), "demo_0/t: not strictly increasing at sample 5"),
        (
            lambda f: f["data"].attrs.__setitem__(
                "channels",
                json.dumps(
                    [
                        {"name": "pos", "dim": 3, "role": "motor"},
                        {"name": "force", "dim": 1, "role": "sensor"},
                    ]
                ),
            ),
            "demo_0/obs/pos: dim 2, channels say 3",
        ),
        (
            lambda f: f["data"].attrs.__setitem__(
                "channels", json.dumps([{"name": "pos", "dim": 2, "role": "arm"}])
            ),
            "role 'arm'",
        ),
        (lambda f: f["data/demo_0/obs"].__delitem__("cam"), "demo_0: missing channel obs/cam"),
        (lambda f: f["data/demo_0"].__delitem__("params"), "demo_0: missing dataset params"),
        (lambda f: f["mask/train"].__setitem__(0, b"demo_9"), "/mask/train names demo_9"),
        # fields of the wrong kind: each read is checked before it is used
        (lambda f: f["data/demo_0"].attrs.__setitem__("num_samples", "abc"), "'num_samples' is"),
        (lambda f: set_channel(f, shape=16), "shape 16, expected a list of sizes"),
        (lambda f: replace(f, "mask/train", group=True), "/mask/train is not a list of demo names"),
        (lambda f: replace(f, "data/demo_1/obs/force", group=True), "demo_1/obs/force: is a group"),
        (lambda f: replace(f, "data/demo_0/t", data=np.array([b"a"] * 10)), "demo_0/t: holds |S1 values"),
        (
            lambda f: replace(f, "data/demo_0/obs/force", shape=(10, 10**10), chunks=(1, 1000)),
            "demo_0/obs/force: dim 10000000000, channels say 1",
        ),
        (lambda f: f["data"].attrs.__setitem__("format_version", 99), "written by a newer cnmp"),
        (lambda f: set_channel(f, name="../../esc"), "channel '../../esc': expected a plain name"),
        (lambda f: f["data"].attrs.__setitem__("task", '{"name": "../x"}'), "name '../x': expected a plain"),
        (lambda f: f["data"].attrs.__setitem__("task", "[1]"), "attr 'task' is [1], expected a JSON object"),
    ],
)
def test_each_malformed_file_gives_one_error_naming_file_demo_and_channel(tmp_path, edit, message):
    path = corrupt(write(tmp_path / "d.h5", [make_demo(10, 0), make_demo(8, 1)]), edit)
    with pytest.raises(CnmpError) as err:
        load_demos(path)
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_a_file_that_is_not_hdf5_is_refused(tmp_path):
    path = tmp_path / "junk.h5"
    path.write_bytes(b"not hdf5 at all")
    with pytest.raises(CnmpError, match="not a readable HDF5 file"):
        load_demos(path)


def test_writer_refuses_to_resume_a_file_of_another_task(tmp_path):
    path = write(tmp_path / "d.h5", [make_demo(5, 0)])
    with pytest.raises(CnmpError, match="other channels or task"):
        DemoWriter(path, CHANNELS, {"name": "other"})


def test_killed_recording_leaves_complete_demos_and_resumes_to_the_same_file(tmp_path):
    path = tmp_path / "rooms.h5"
    settings = {"n_demos": 1000, "n_valid": 0, "steps": 20, "seed": 1}
    args = [
        sys.executable,
        "-m",
        "cnmp_cli.cli",
        "record",
        "rooms",
        "--n-demos",
        "1000",
        "--n-valid",
        "0",
        "--steps",
        "20",
        "--seed",
        "1",
        "--commit-every",
        "0",
        "--out",
        str(path),
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # wait for the first commit of demos, then kill without warning
        time.sleep(0.05)
        if path.exists() and path.stat().st_size > 200_000:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = load_demos(path)
    assert 0 < len(partial.demos) < 1000
    assert all(d.num_samples == 20 for d in partial.demos)
    assert partial.masks["train"] == [d.name for d in partial.demos]

    resumed = load_demos(record("rooms", path, **settings).path)
    clean = load_demos(record("rooms", tmp_path / "clean.h5", **settings).path)
    assert len(resumed.demos) == len(clean.demos) == 1000
    for a, b in zip(resumed.demos, clean.demos, strict=True):
        np.testing.assert_array_equal(a.obs["y"], b.obs["y"])
        np.testing.assert_array_equal(a.obs["image"], b.obs["image"])


def test_resumed_recording_equals_an_uninterrupted_one(tmp_path):
    full = load_demos(record("obstacle2d", tmp_path / "full.h5", n_demos=6, n_valid=2, seed=3).path)
    part = tmp_path / "part.h5"
    with DemoWriter(part, full.channels, full.task) as w:  # as if killed after three demos
        for d in full.demos[:3]:
            w.append(Demo("", d.t, d.obs), "train")
    resumed = load_demos(record("obstacle2d", part, n_demos=6, n_valid=2, seed=3).path)
    assert resumed.masks == full.masks
    for a, b in zip(full.demos, resumed.demos, strict=True):
        np.testing.assert_array_equal(a.obs["y"], b.obs["y"])
