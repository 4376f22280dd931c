"""Every subcommand, deliberately misused: one line naming what is wrong, exit code 2, no traceback, and
nothing written or changed. Also two recorders on one file, and a demo file that grows linearly."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from cnmp_cli import CnmpError, cli, load_demos, record


@pytest.fixture(scope="module")
def template(tmp_path_factory, obstacle_file, trained_run) -> Path:
    """What every workspace starts from, made once per module: a demo file, a binary file, a folder named
    like a file, a run and the hostile files."""
    root = tmp_path_factory.mktemp("template")
    shutil.copy(obstacle_file, root / "demos.h5")
    (root / "binary.csv").write_bytes(bytes(range(256)) * 4)
    (root / "taken.h5").mkdir()
    (root / "other.json").write_text('{"not": "an export"}')
    (root / "notes").mkdir()
    (root / "notes" / "todo.txt").write_text("mine")
    shutil.copytree(trained_run.run_dir, root / "run")
    _hostile_files(root, root / "run")
    return root


@pytest.fixture
def workspace(tmp_path, template, monkeypatch):
    """A working folder of its own, a copy of ``template``."""
    work = tmp_path / "work"
    shutil.copytree(template, work, symlinks=True)
    os.mkfifo(work / "fifo.h5")  # made here: a copy would block reading it
    monkeypatch.chdir(work)
    return work


def _hostile_files(root: Path, run: Path) -> None:
    """Files a careless or hostile source leaves: demo files with a channel that leads out of a folder or
    of a newer format, run folders whose checkpoint is flipped, pickled or oversized, a folder named like a
    CSV, a binary CSV, bags that are no bags and a config folder of broken YAML."""
    import json
    import pickle

    for name, key, value in (
        ("escape.h5", "channels", lambda d: d.attrs["channels"].replace('"x"', '"../esc"')),
        ("newer.h5", "format_version", lambda d: 99),
        ("infinite.h5", "channels", lambda d: d.attrs["channels"].replace('"dim": 1', '"dim": Infinity', 1)),
        ("imagex.h5", "channels", lambda d: d.attrs["channels"].replace('"motor"', '"image"', 1)),
    ):
        shutil.copy(root / "demos.h5", root / name)
        with h5py.File(root / name, "a") as f:
            f["data"].attrs[key] = value(f["data"])
    for name, edit in (
        ("badmask.h5", lambda f: f["mask/train"].__setitem__(0, b"\xff\xfe")),
        ("twice.h5", lambda f: f["mask/valid"].__setitem__(0, f["mask/train"][0])),
        ("emptytrain.h5", lambda f: f["mask/train"].resize((0,))),
    ):
        shutil.copy(root / "demos.h5", root / name)
        with h5py.File(root / name, "a") as f:
            edit(f)
    record("tanh-blend", root / "other.h5")
    record("obstacle2d", root / "testonly.h5", n_demos=0, n_valid=0, n_test=2)
    for name in ("flipped", "pickled", "huge", "lastpickled", "wide", "evil", "badstep", "badmetrics"):
        shutil.copytree(run, root / name)
    for name, edit in (
        ("wide", lambda m: m["model"].__setitem__("hidden", 10**30)),
        ("evil", lambda m: m.__setitem__("task", "../../evil")),
    ):
        meta = json.loads((root / name / "model.json").read_text())
        edit(meta)
        (root / name / "model.json").write_text(json.dumps(meta))
    last = json.loads((root / "badstep/last.json").read_text())
    last["info"]["step"] = -5
    (root / "badstep/last.json").write_text(json.dumps(last))
    (root / "badmetrics/metrics.csv").write_text("foo,bar\n1,2\n")
    (root / "m.onnx").write_text("someone else's model")
    from PIL import Image

    Image.new("RGB", (4, 4)).save(root / "foreign.png")  # a picture of the user's
    (root / "badtask/task").mkdir(parents=True)
    (root / "badtask/task/obstacle2d.yaml").write_text("task:\n  name: obstacle2d\n  dataset: [\n")
    weights = bytearray((root / "flipped/model.safetensors").read_bytes())
    middle = len(weights) // 2
    weights[middle : middle + 64] = bytes(b ^ 0xFF for b in weights[middle : middle + 64])
    (root / "flipped/model.safetensors").write_bytes(bytes(weights))
    (root / "pickled/model.json").write_bytes(pickle.dumps({"format": "cnmp-checkpoint"}))
    (root / "lastpickled/last.json").write_bytes(pickle.dumps({"format": "cnmp-checkpoint"}))
    meta = json.loads((root / "huge/model.json").read_text())
    meta["model"]["hidden"] = 100_000
    (root / "huge/model.json").write_text(json.dumps(meta))
    (root / "csvs/sub.csv").mkdir(parents=True)
    (root / "bincsvs").mkdir()
    shutil.copy(root / "binary.csv", root / "bincsvs/a.csv")
    (root / "junk.bag").write_bytes(bytes(range(256)) * 8)
    (root / "badbag").mkdir()
    (root / "badbag/metadata.yaml").write_text("rosbag2_bagfile_information: {version: 5\n")
    (root / "badconf").mkdir()
    (root / "badconf/config.yaml").write_text("task:\n  name: [unclosed\n")


def _main(monkeypatch, args: list[str]) -> int:
    """``cnmp ARGS`` in this process (the SIGTERM handler it installs is put back): its exit code."""
    monkeypatch.setattr(sys, "argv", ["cnmp", *args])
    previous = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(SystemExit) as stopped:
            cli.main()
    finally:
        signal.signal(signal.SIGTERM, previous)
    return stopped.value.code


def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every file's bytes and every folder (None), by path: a folder made and left empty shows too."""
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None for p in root.rglob("*")}


CASES = [
    (
        ["record", "tanh-blend", "--arg", "k=abc", "--out", "a.h5"],
        "k='abc': task tanh-blend expects a finite",
    ),
    (["record", "tanh-blend", "--arg", "k=nan", "--out", "a.h5"], "expects a finite number"),
    (["record", "ur10-pick-place", "--arg", "settings=[[3,3],[4", "--out", "a.h5"], "not a value"),
    (["record", "ur10-pick-place", "--arg", "settings=[3,3]", "--out", "a.h5"], "expects a non-empty list"),
    (["record", "obstacle2d", "--seed", "-1", "--out", "a.h5"], "--seed -1: expected a seed >= 0"),
    (["record", "obstacle2d", "--out", "/proc/x.h5"], "/proc/x.h5: cannot write here"),
    (["record", "obstacle2d", "--n-demos", "0", "--out", "a.h5"], "--n-demos"),
    (["record", "obstacle2d", "--arg", "noequals", "--out", "a.h5"], "expected KEY=VALUE"),
    (["record", "obstacle2d", "--arg", "k=1", "--out", "a.h5"], "unknown argument 'k'"),
    (["record", "obstacle2d", "--render", "x.gif", "--out", "a.h5"], "not simulated"),
    (["record", "lever-up", "--out", "demos.h5"], "demos.h5: exists and is a cnmp-demos file"),
    (["record", "nosuch"], "unknown task 'nosuch'"),
    (["record", "obstacle2d", "--workers", "0", "--out", "a.h5"], "--workers 0: expected a number of"),
    (["record", "obstacle2d", "--workers", "-2", "--out", "a.h5"], "--workers -2: expected a number of"),
    (["record", "obstacle2d", "--workers", "many", "--out", "a.h5"], "--workers many: expected a number"),
    (["record", "obstacle2d", "--backend", "dask", "--out", "a.h5"], "--backend dask: expected one of loky"),
    (["record", "lever-up", "--workers", "2", "--out", "l.h5"], "lever-up records its shapes in one"),
    (["train", "trainer.n_min=10", "trainer.n_max=2"], "trainer.n_min=10 is above trainer.n_max=2"),
    (["train", "run_dir=/proc/forbidden", "task.dataset=demos.h5"], "run_dir=/proc/forbidden: cannot create"),
    (["train", "trainer.steps=true", "task.dataset=demos.h5"], "trainer.steps=True: Input should be a valid"),
    (["train", "trainer.lr_min=1", "task.dataset=demos.h5"], "trainer.lr_min=1.0 is above trainer.lr"),
    (["train", "model.hiden=3"], "unknown key 'model.hiden'"),
    (["train", "task=file"], "task.dataset is not set, expected data=FILE"),
    (["train", "--nproc", "0"], "--nproc"),
    (["train", "trainer.resume=run", "model.hidden=64"], "model.hidden was 128, cannot become 64 on resume"),
    (["train", "trainer.resume=run", "trainer.steps=10"], "trainer.steps=10 is below the run's 10000"),
    (["train", "trainer.resume=notes"], "expected a run folder made by cnmp train"),
    (["predict", "run", "--steps", "100000000"], "--steps"),
    (["predict", "run", "--cond", "t=0,x=0", "--plot", "p.jpg2"], "--plot p.jpg2: unknown suffix"),
    (["predict", "run", "--cond-file", "binary.csv"], "binary.csv: not a CSV text file"),
    (["predict", "run", "--cond", "t=0,x=1,x=2"], "x is given twice"),
    (["predict", "run", "--cond", "t=0,x=0", "--sigma-lw", "-1"], "--sigma-lw -1: expected a width > 0"),
    (["predict", "run", "--cond", "t=0,x=0", "--out", "demos.h5"], "demos.h5: exists and is a cnmp-demos"),
    (["predict", "run", "--cond", "t=0,x=0", "--out", "taken.h5"], "taken.h5: is a folder"),
    (["predict", "run", "--demo", "demo_99"], "no demo 'demo_99'"),
    (["predict", "notes", "--cond", "t=0,x=0"], "no trained model here"),
    (["execute", "run", "--max-halt", "1e9"], "--max-halt 1e+09: expected seconds in [0, --timeout 600]"),
    (["execute", "run", "--timeout", "0"], "--timeout 0: expected a number of seconds > 0"),
    (["execute", "run", "--out", "taken.h5"], "taken.h5: is a folder"),
    (["execute", "run", "--render", "r.xyz"], "--render r.xyz: unknown suffix"),
    (["execute", "run", "--perturb", "mass:heavy@0.5"], "mass:+KG@PHASE"),
    (["execute", "run", "--perturb", "mass:+1@liftoff"], "PHASE may be lift or lift+DPHASE"),
    (["execute", "run", "--halt-threshold", "motor=-1"], "expected a threshold >= 0"),
    (["execute", "run", "--out", "demos.h5"], "demos.h5: exists and is a cnmp-demos file"),
    (["execute", "run"], "not a simulated task"),
    (
        ["import", "csv", "notes", "--out", "demos.csv"],
        "--out demos.csv: unknown suffix '.csv', expected .h5",
    ),
    (["export", "run", "--out", "m.tflite"], "m.tflite: expected a .pt2 (torch.export) or .onnx file"),
    (["export", "run", "--out", "other.onnx"], "other.json: exists and is not a file this command writes"),
    (["reproduce", "obstacle2d", "--quick", "--seed", "-1"], "--seed -1: expected a seed >= 0"),
    (["reproduce", "obstacle3d"], "unknown experiment 'obstacle3d'"),
    (
        ["reproduce", "tanh-blend", "--seeds", "0", "--out", "r"],
        "--seeds 0: expected a number of training seeds",
    ),
    (["reproduce", "tanh-blend", "--run", "run", "--seeds", "2", "--out", "r"], "expected --seeds 1"),
    (["reproduce", "--summary", "--out", "notes"], "summary.json: no such summary"),
    (["reproduce", "rooms", "--summary"], "--summary: rewrites the whole table"),
    (["reproduce", "obstacle2d", "--out", "notes"], "notes: exists and is not a file this command writes"),
    (["reproduce", "obstacle2d", "rooms", "--run", "run", "--out", "r"], "expected one experiment name"),
    (["inspect", "nothere.h5"], "nothere.h5: no such file"),
    (["inspect", "binary.csv"], "binary.csv: not a readable HDF5 file"),
    (["bench", "gpu"], "unknown suite"),
    # --force replaces another kind's file only once every check has passed: a later error keeps it
    (["record", "tanh-blend", "--arg", "k=abc", "--out", "binary.csv", "--force"], "expects a finite"),
    (
        ["predict", "run", "--cond", "t=0,x=0", "--sigma-lw", "-1", "--out", "binary.csv", "--force"],
        "--sigma-lw",
    ),
    (["execute", "run", "--out", "demos.h5", "--force"], "not a simulated task"),
    (["export", "notes", "--out", "other.onnx", "--force"], "no trained model here"),
    (["export", "run", "--out", "other.tflite", "--force"], "other.tflite: expected a .pt2"),
    (["record", "lever-up", "--workers", "2", "--out", "binary.csv", "--force"], "in one process"),
    (["lever-up", "nothere.h5"], "nothere.h5: cannot read as HDF5"),
    # --force replaces a file, never a folder of the user's files
    (["record", "tanh-blend", "--out", "notes", "--force"], "notes: is a folder, expected a file name"),
    (["record", "obstacle2d", "--out", "taken.h5"], "taken.h5: is a folder"),
    # a name from a file never becomes a path out of the output folder
    (["export-data", "escape.h5", "--to", "lerobot", "a/b/c/out"], "channel '../esc': expected a plain"),
    # a corrupt or hostile run folder is one line before anything is used or allocated
    (["predict", "flipped", "--cond", "t=0,x=0"], "does not match the SHA-256 in model.json"),
    (["predict", "pickled", "--cond", "t=0,x=0"], "pickled/model.json: not text (binary data)"),
    (["predict", "huge", "--cond", "t=0,x=0"], "(128,) in the weights, (100000,) from the model"),
    (["export", "flipped", "--out", "m2.onnx"], "does not match the SHA-256"),
    (["train", "trainer.resume=lastpickled"], "lastpickled/last.json: not text (binary data)"),
    # malformed demo files
    (["inspect", "newer.h5"], "newer.h5: written by a newer cnmp (format_version 99)"),
    (["inspect", "escape.h5"], "expected a plain name"),
    # the user's mistakes that were internal errors
    (["inspect", "taken.h5"], "taken.h5: is a folder, expected an HDF5 demonstration file"),
    (["train", "task.dataset=taken.h5"], "taken.h5: is a folder, expected an HDF5"),
    (["predict", "run", "--cond-file", "notes"], "--cond-file notes: is a folder"),
    (["import", "csv", "csvs", "--out", "x.h5"], "csvs: no .csv files"),
    (["import", "csv", "bincsvs", "--out", "x.h5"], "a.csv: not a CSV text file"),
    (["train", "--config-dir", "badconf", "task.dataset=demos.h5"], "config.yaml, line 3: not valid YAML"),
    (["train", "=5"], "=5: an override without a key, expected KEY=VALUE"),
    (["train", "task.dataset=demos.h5", "model.hidden=1000000"], "model.hidden=1000000, model.latent=128"),
    (["execute", "run", "--seed", "-1"], "--seed -1: expected a seed >= 0"),
    (["execute", "run", "--render", "/proc/x.gif"], "--render /proc/x.gif: cannot write in /proc"),
    (["export-data", "demos.h5", "--to", "lerobot", "/proc/out"], "/proc/out: cannot write in /proc"),
    (["predict", "run", "--data", "other.h5", "--split", "train"], "other.h5: has no channel 'x' of dim 1"),
    (["train", "task.dataset=testonly.h5"], "holds no training demos (only test ones)"),
    # a second reviewer's cases
    (["inspect", "infinite.h5"], "has dim inf, expected a whole number"),
    (["inspect", "fifo.h5"], "fifo.h5: not a regular file (a FIFO, socket or device)"),
    (["inspect", "badmask.h5"], "/mask/train holds a name that is not text"),
    (["inspect", "twice.h5"], "is in /mask/train and in /mask/valid, expected one of them"),
    (["train", "task.dataset=imagex.h5"], "expected (N, H, W[, C]) uint8 images"),
    (["train", "task.dataset=emptytrain.h5"], "/mask/train is empty"),
    (["predict", "wide", "--cond", "t=0,x=0"], "Input should be less than or equal to 16777216"),
    (["predict", "evil", "--cond", "t=0,x=0"], "task '../../evil': expected a plain name"),
    (["train", "trainer.resume=badstep", "trainer.steps=20000"], "info.step -5"),
    (["train", "trainer.resume=badmetrics", "trainer.steps=20000"], "badmetrics/metrics.csv: not the"),
    (["export", "run", "--out", "m.onnx"], "m.onnx: exists and is not a file this command writes"),
    (["export", "run", "--out", "binary.csv/m.onnx"], "binary.csv is a file, expected a folder"),
    (["train", "--config-dir", "badtask", "task.dataset=demos.h5"], "obstacle2d.yaml, line 4: not valid"),
    (["train", "model.encoder_layers=1000000", "task.dataset=demos.h5"], "less than or equal to 1000"),
    (["predict", "run", "--cond", "t=0,x=0", "--plot", "foreign.png"], "foreign.png: exists and is not a"),
    (["train", "task.dataset=demos.h5", "trainer.batch_size=100000000"], "trainer.batch_size=100000000: the"),
    # lines that named the wrong thing or took several lines
    (["import", "rosbag", "junk.bag", "--split-gap", "-1", "--out", "j.h5"], "--split-gap -1: expected a"),
    (["import", "rosbag", "badbag", "--out", "j.h5"], "badbag: cannot be read as a ROS bag"),
    # cnmp compare: every refusal before any training
    (["compare", "demos.h5", "--cond", "middle"], "--cond middle: expected start, start+end, start+mid or"),
    (["compare", "demos.h5", "--cond", "random:0"], "--cond random:0: expected start"),
    (["compare", "demos.h5", "--split", "train"], "--split train: expected valid or test"),
    (["compare", "demos.h5", "--split", "test"], "demos.h5 has no test demos apart from the training ones"),
    (["compare", "binary.csv"], "binary.csv: not a readable HDF5 file"),
    (["compare", "missing.h5"], "missing.h5: no such file, expected an HDF5 demonstration file"),
    (["compare", "run", "trainer.steps=10"], "a run is compared as it was trained, expected no overrides"),
    (["compare", "demos.h5", "--out", "notes"], "notes: exists and is not a file this command writes"),
    (
        ["compare", "demos.h5", "data=other.h5"],
        "data=other.h5: compare trains on demos.h5 into comparison/runs",
    ),
    (["compare", "demos.h5", "run_dir=elsewhere"], "run_dir=elsewhere: compare trains on demos.h5 into"),
    (["compare", "demos.h5", "trainer.stepz=10"], "unknown key 'trainer.stepz'"),
    (["compare", "demos.h5", "--out", "binary.csv"], "--out binary.csv: is a file, expected a folder"),
]


@pytest.mark.parametrize("args, fragment", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_misuse_is_one_line_exit_2_and_leaves_everything_as_it_was(
    workspace, capsys, monkeypatch, args, fragment
):
    before = _snapshot(workspace)
    code = _main(monkeypatch, args)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert fragment in lines[0], lines[0]
    assert _snapshot(workspace) == before  # nothing written, nothing changed


def test_force_replaces_another_kind_of_file_when_the_command_runs(workspace, monkeypatch):
    assert _main(monkeypatch, ["record", "tanh-blend", "--out", "other.json", "--force"]) == 0
    assert len(load_demos(workspace / "other.json").demos) == 2
    assert _main(monkeypatch, ["predict", "run", "--cond", "t=0,x=0", "--out", "binary.csv", "--force"]) == 0
    assert (workspace / "binary.csv").read_text().startswith("t,x_mean,")
    for force in (["--force"], []):  # the user's picture replaced with --force; then our plot without it
        args = ["predict", "run", "--cond", "t=0,x=0", "--plot", "foreign.png", *force]
        assert _main(monkeypatch, args) == 0
    assert (workspace / "foreign.png").stat().st_size > 1000


def test_a_second_recorder_on_the_same_file_is_refused_and_the_first_one_finishes(tmp_path):
    out = tmp_path / "o.h5"
    args = [sys.executable, "-m", "cnmp_cli.cli", "record", "rooms", "--n-demos", "400", "--steps", "20"]
    first = subprocess.Popen([*args, "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    lock = tmp_path / "o.h5.lock"
    deadline = time.monotonic() + 120
    while not (lock.exists() and lock.read_text()):  # until the first holds the lock
        assert first.poll() is None and time.monotonic() < deadline, "the first recorder never held the lock"
        time.sleep(0.01)
    second = subprocess.run([*args, "--out", str(out)], capture_output=True, text=True)
    assert second.returncode == 2 and "is writing it" in second.stderr and "pid" in second.stderr
    assert first.wait(timeout=300) == 0, first.stderr.read()
    assert len(load_demos(out).demos) == 400 + 50


@pytest.mark.parametrize("force", [False, True])
def test_a_file_another_process_is_writing_is_never_replaced_and_the_refusal_names_the_writer(
    tmp_path, monkeypatch, capsys, force
):
    """The file in the middle of a commit (not readable as a demo file then) while its writer holds the
    lock: a second ``record`` names the writer, with or without --force, and the file stays as it was."""
    from cnmp_cli.data.files import lock, release

    out = tmp_path / "c.h5"
    out.write_bytes(b"half-committed " * 100)
    before = out.read_bytes()
    handle = lock(out, "cnmp record (pid 4242)")
    monkeypatch.chdir(tmp_path)
    try:
        code = _main(monkeypatch, ["record", "obstacle2d", "--out", "c.h5", *(["--force"] if force else [])])
    finally:
        release(handle)
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert code == 2 and "cnmp record (pid 4242) (pid " in line and "is writing it" in line, line
    assert out.read_bytes() == before


@pytest.mark.parametrize(
    "module, args, extra",
    [
        ("rosbags", ["import", "rosbag", "junk.bag", "--out", "j.h5"], "import"),
        ("pyarrow", ["export-data", "demos.h5", "--to", "lerobot", "out"], "import"),
        ("onnxscript", ["export", "run", "--out", "m.onnx"], "onnx"),
        ("gmr", ["reproduce", "obstacle2d", "--quick", "--run", "run", "--out", "r"], "reproduce"),
    ],
)
def test_a_command_whose_extra_is_not_installed_names_it_in_one_line_before_any_work(
    workspace, capsys, monkeypatch, module, args, extra
):
    monkeypatch.setitem(sys.modules, module, None)  # as if not installed: its import fails
    before = _snapshot(workspace)
    code = _main(monkeypatch, args)
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert code == 2 and f"needs {module}, which is not installed: pip install 'cnmp[{extra}]'" in line, line
    assert _snapshot(workspace) == before


def test_a_closed_pipe_exits_141_not_the_code_for_a_task_not_achieved(obstacle_file):
    """``cnmp inspect FILE | head -1`` and ``cnmp --help | head -1``: the reader leaves before the output."""
    for args in (["inspect", str(obstacle_file)], ["--help"]):
        proc = subprocess.Popen(
            [sys.executable, "-m", "cnmp_cli.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        proc.stdout.close()
        assert proc.wait(timeout=120) == 141 and not proc.stderr.read(), args


@pytest.mark.parametrize(
    "scene", [{"h_o": float("nan"), "h_w": 3}, {"h_o": 3, "h_w": -5}, {"h_o": "a", "h_w": 1}]
)
def test_a_pick_place_scene_of_no_height_is_refused_naming_the_level(scene):
    import numpy as np

    from cnmp_cli.tasks import get_task

    task = get_task("ur10-pick-place")
    wrong = next(k for k, v in scene.items() if not (isinstance(v, int | float) and v >= 0))
    with pytest.raises(CnmpError, match=f"--arg {wrong}=.*expected a height level >= 0"):
        task.episode_scene(np.random.default_rng(0), None, scene)
    with pytest.raises(CnmpError, match="--params h_w=-1.0: expected a height level"):
        task.episode_scene(np.random.default_rng(0), np.array([2.0, -1.0]), {})


def test_a_complete_file_is_reused_while_another_process_holds_its_lock(tmp_path):
    """What `reproduce --jobs` does: two seeds of one experiment read the recording that its first seed
    made; only a recording that still has demos to add needs the writer's lock."""
    from cnmp_cli.data.files import lock, release

    out = record("obstacle2d", tmp_path / "o.h5", n_demos=4, n_valid=1).path
    handle = lock(out, "cnmp record (pid 1)")  # another writer, as far as record() can tell
    try:
        again = record("obstacle2d", out, n_demos=4, n_valid=1)
        assert again.recorded == 0 and len(load_demos(out).demos) == 5
        with pytest.raises(CnmpError, match="is writing it"):  # other settings: the writer's checks
            record("obstacle2d", out, n_demos=6, n_valid=1)
    finally:
        release(handle)


def test_the_demo_file_grows_linearly_and_stays_near_the_size_of_its_arrays(tmp_path):
    sizes = {}
    for n in (500, 2000):
        path = record("obstacle2d", tmp_path / f"o{n}.h5", n_demos=n, n_valid=0, commit_every_s=0.05).path
        arrays = sum(d.t.nbytes + sum(a.nbytes for a in d.obs.values()) for d in load_demos(path).demos)
        sizes[n] = path.stat().st_size
        assert sizes[n] < 1.3 * arrays + 200_000, (n, sizes[n], arrays)
        with h5py.File(path) as f:
            assert len(f["mask/train"]) == n
    assert sizes[2000] / sizes[500] < 4.5  # linear, not quadratic


def test_a_record_killed_at_any_moment_after_a_second_keeps_every_committed_demo(tmp_path):
    out = tmp_path / "o.h5"
    args = [
        sys.executable,
        "-m",
        "cnmp_cli.cli",
        "record",
        "obstacle2d",
        "--n-demos",
        "200000",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(600):  # a second after the first commit, kill without warning
        if out.exists():
            break
        subprocess.run(["sleep", "0.02"])
    subprocess.run(["sleep", "1.3"])
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = load_demos(out)
    assert len(kept.demos) > 100 and kept.masks["train"] == [d.name for d in kept.demos]


def test_sigterm_stops_training_at_a_step_boundary_with_exit_143_and_a_resumable_run(obstacle_file, tmp_path):
    args = [
        sys.executable,
        "-m",
        "cnmp_cli.cli",
        "train",
        f"task.dataset={obstacle_file}",
        f"run_dir={tmp_path}",
    ]
    proc = subprocess.Popen(
        [*args, "trainer.steps=100000", "trainer.val_every=50"], stderr=subprocess.PIPE, text=True
    )
    for _ in range(1200):
        if list(tmp_path.glob("obstacle2d/*/metrics.csv")):
            break
        subprocess.run(["sleep", "0.05"])
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) == 143
    (run,) = tmp_path.glob("obstacle2d/*")
    assert f"trainer.resume={run}" in proc.stderr.read()
    assert (run / "last.json").exists()


def test_an_internal_error_is_one_line_exit_70_and_its_traceback_in_a_log_file(
    obstacle_file, capsys, monkeypatch, tmp_path
):
    import tempfile

    import cnmp_cli.data.format

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the CLI logs to tempfile.gettempdir()

    def broken(path):
        raise RuntimeError("a bug")

    monkeypatch.setattr(cnmp_cli.data.format, "load_demos", broken)
    code = _main(monkeypatch, ["inspect", str(obstacle_file)])
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert code == 70 and "internal error: RuntimeError: a bug" in line
    log = Path(line.split("traceback in ")[1].split(";")[0])
    assert log.parent == tmp_path and "Traceback" in log.read_text() and "a bug" in log.read_text()
