"""The package works once installed as a wheel: the default configs ship inside it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from cnmp_cli.errors import EXTRAS

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_a_wheel_without_extras_records_trains_predicts_and_executes_from_an_empty_folder(tmp_path):
    """The core install (no extra; their modules hidden) runs the pipeline, and a command that needs an
    extra says which, in one line."""
    source = tmp_path / "source"  # a copy, so that the build leaves nothing in the repository
    for folder in ("cnmp_cli", "conf"):
        shutil.copytree(REPO / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", source)
    dist = tmp_path / "dist"
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist)]
    subprocess.run([*build, str(source)], check=True, capture_output=True)
    (wheel,) = dist.glob("cnmp-*.whl")
    shipped = zipfile.ZipFile(wheel).namelist()
    packaged = {str(p.relative_to(REPO / "conf")) for p in (REPO / "conf").rglob("*.yaml")}
    assert packaged and {f"cnmp_cli/conf/{name}" for name in packaged} <= set(shipped)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    install = [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)]
    subprocess.run(install, check=True, capture_output=True)
    # the dependencies come from this environment's site-packages (a path line, not its .pth files, so
    # that the editable install of the repository is not seen) ...
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # ... less every optional dependency: the core install, as if no extra were installed
    deps = tmp_path / "core-deps"
    deps.mkdir()
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if entry.name.split(".")[0] not in EXTRAS:
            (deps / entry.name).symlink_to(entry)
    Path(site, "_cnmp_test_deps.pth").write_text(f"{deps}\n")
    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    cnmp = [str(venv / "bin" / "cnmp")]

    def run(*args: str) -> str:
        proc = subprocess.run([*cnmp, *args], cwd=work, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return proc.stdout

    where = subprocess.run(
        [str(python), "-c", "import cnmp_cli; print(cnmp_cli.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    ).stdout
    assert str(venv) in where, where  # the wheel's copy, not the repository
    run("record", "obstacle2d")
    out = run("train", "trainer.steps=200", "trainer.val_every=100", "model.hidden=32", "model.latent=32")
    assert "best val_mae" in out
    out = run("predict", "runs/obstacle2d", "--cond", "t=0,x=0,y=0.2", "--out", "pred.csv")
    assert (work / "pred.csv").exists() and "x mean" in out
    run("record", "ur10-pick-place", "--n-demos", "2", "--n-valid", "0")
    run("train", "task=ur10-pick-place", "trainer.steps=50", "trainer.val_every=50")
    proc = subprocess.run(
        [*cnmp, "execute", "runs/ur10-pick-place", "--params", "h_o=2,h_w=2"],
        cwd=work, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode in (0, 1) and "final placement error" in proc.stdout, proc.stderr  # 1: not placed
    for args, extra in (
        (["import", "rosbag", "pred.csv", "--out", "b.h5"], "import"),
        (["export", "runs/obstacle2d", "--out", "m.onnx"], "onnx"),
        (["reproduce", "obstacle2d", "--quick", "--run", "runs/obstacle2d"], "reproduce"),
    ):
        proc = subprocess.run([*cnmp, *args], cwd=work, env=env, capture_output=True, text=True, timeout=600)
        (line,) = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and f"pip install 'cnmp[{extra}]'" in line, proc.stderr


def test_pyproject_names_every_package_of_the_tree():
    """The wheel's package list is written out (conf/ maps to cnmp_cli.conf): a new folder must join it."""
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {
        ".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "cnmp_cli").rglob("__init__.py")
    } | {"cnmp_cli.conf"}
    assert listed == folders
