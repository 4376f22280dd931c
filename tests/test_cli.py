"""Every subcommand through the real ``cnmp`` entry point, and each bad input: exit code 2, one line."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from .conftest import run_cli


def assert_one_line_error(proc, *fragments):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A folder where the CLI recorded and trained, as a user would."""
    root = tmp_path_factory.mktemp("cli")
    data = root / "demos.h5"
    proc = run_cli("record", "obstacle2d", "--seed", "2", "--out", str(data))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli(
        "train",
        f"task.dataset={data}",
        f"run_dir={root / 'runs'}",
        "trainer.steps=300",
        "trainer.val_every=100",
        "model.hidden=32",
        "model.latent=32",
    )
    assert proc.returncode == 0, proc.stderr
    assert "best val_mae" in proc.stdout
    return root


def test_record_then_inspect_shows_channels_demos_and_masks(workspace):
    proc = run_cli("inspect", str(workspace / "demos.h5"))
    assert proc.returncode == 0, proc.stderr
    for word in ("obstacle2d", "demo_9", "motor", "train (6)", "valid (4)"):
        assert word in proc.stdout


def test_predict_writes_the_prediction_and_a_plot(workspace):
    out, png = workspace / "pred.csv", workspace / "pred.png"
    proc = run_cli(
        "predict",
        str(workspace / "runs"),
        "--cond",
        "t=0.2,x=0.2,y=-0.37",
        "--cond",
        "t=1,y=0.1",
        "--steps",
        "50",
        "--out",
        str(out),
        "--plot",
        str(png),
    )
    assert proc.returncode == 0, proc.stderr
    assert len(out.read_text().splitlines()) == 51
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_predict_with_a_member_run_predicts_as_their_ensemble(workspace):
    out = workspace / "ensemble.csv"
    run = str(workspace / "runs")
    query = ["--cond", "t=0,x=0,y=0.1", "--steps", "20"]
    proc = run_cli("predict", run, "--member", run, *query, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    alone = workspace / "alone.csv"
    assert run_cli("predict", run, *query, "--out", str(alone)).returncode == 0
    # a run with itself: the mixture of two equal Gaussians is that Gaussian
    a, b = (np.loadtxt(f, delimiter=",", skiprows=1) for f in (out, alone))
    assert a.shape == b.shape and np.allclose(a, b, atol=1e-5)


def test_predict_writes_its_files_before_its_table_so_a_closed_pipe_loses_none(workspace):
    """``cnmp predict ... | head -1``: the reader is gone before the table is printed; the files are kept."""
    import subprocess
    import sys

    out, png = workspace / "piped.csv", workspace / "piped.png"
    args = [
        "predict",
        str(workspace / "runs"),
        "--cond",
        "t=0,x=0,y=0.1",
        "--out",
        str(out),
        "--plot",
        str(png),
    ]
    proc = subprocess.Popen([sys.executable, "-m", "cnmp_cli.cli", *args], stdout=subprocess.PIPE)
    proc.stdout.close()  # nothing read: the first print meets a closed pipe
    proc.wait(timeout=300)
    assert out.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_predict_from_a_demo_conditions_on_its_first_point(workspace):
    proc = run_cli(
        "predict", str(workspace / "runs"), "--demo", "demo_7", "--plot", str(workspace / "d7.png")
    )
    assert proc.returncode == 0, proc.stderr
    assert (workspace / "d7.png").exists()


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["predict", "RUNS", "--cond", "t=0.5,z=1"], ["unknown channel 'z'", "expected one of x, y"]),
        (["predict", "RUNS", "--cond", "t=0.5,x=[1,2]"], ["x has 2 values, expected 1"]),
        (["predict", "RUNS", "--cond", "t=2,x=1"], ["t=2.0 is outside [0, 1]"]),
        (["predict", "RUNS", "--cond", "t=0.5,x=1", "--out", "p.txt"], ["unknown suffix '.txt'"]),
        (["predict", "NOWHERE", "--cond", "t=0.5,x=1"], ["no trained model here"]),
        (
            ["predict", "RUNS", "--member", "NOWHERE", "--cond", "t=0.5,x=1"],
            ["nowhere", "no trained model here"],
        ),
        (["predict", "RUNS"], ["no condition given"]),
        (["train", "model.hiden=3"], ["model.hiden"]),
        (["train", "trainer.steps=0"], ["trainer.steps=0", "greater than or equal to 1"]),
        (["train", "task.dataset=NOWHERE.h5"], ["nowhere.h5: no such file"]),
        (["record", "nosuch"], ["unknown task 'nosuch'", "obstacle2d"]),
        (
            ["record", "ur10-pick-place", "--steps", "100", "--out", "x.h5"],
            ["--steps 100", "sets the length"],
        ),
        (["record", "tanh-blend", "--arg", "q=1", "--out", "x.h5"], ["unknown argument 'q'", "k"]),
        (
            ["record", "ur10-visual", "--arg", "wall_gap=0.05", "--out", "x.h5"],
            ["wall_gap=0.05", "expected 0.12 to 0.3"],
        ),
    ],
)
def test_bad_input_gives_exit_code_2_and_one_line_naming_it(workspace, args, fragments):
    args = [
        a.replace("RUNS", str(workspace / "runs")).replace("NOWHERE", str(workspace / "nowhere"))
        for a in args
    ]
    args = [str(workspace / a) if a in ("p.txt", "x.h5") else a for a in args]
    assert_one_line_error(run_cli(*args, cwd=workspace), *fragments)


def test_a_file_with_nan_gives_one_line_naming_file_demo_and_channel(workspace):
    bad = workspace / "nan.h5"
    bad.write_bytes((workspace / "demos.h5").read_bytes())
    with h5py.File(bad, "a") as f:
        f["data/demo_3/obs/y"][7, 0] = np.nan
    assert_one_line_error(run_cli("inspect", str(bad)), str(bad), "demo_3/obs/y", "NaN")


def test_a_corrupt_file_gives_one_line(workspace):
    bad = workspace / "corrupt.h5"
    bad.write_bytes((workspace / "demos.h5").read_bytes()[:3000])
    assert_one_line_error(run_cli("inspect", str(bad)), str(bad), "not a readable HDF5 file")
