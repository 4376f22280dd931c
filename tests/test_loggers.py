"""cnmp_cli.loggers: TensorBoard event files and MLflow runs, read back with each tool's own reader."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from matplotlib.figure import Figure

from cnmp_cli import loggers
from cnmp_cli.errors import CnmpError
from cnmp_cli.loggers import LOGGERS, MLFLOW_RUN_ID, RunLoggers, check_kinds, flatten

CONFIG = {
    "task": {"name": "obstacle2d", "dataset": "datasets/obstacle2d.h5"},
    "model": {"hidden": 128, "layers": [128, 128]},
    "trainer": {"steps": 30, "lr": 1e-3, "resume": None},
    "run_dir": "runs",
}
STEPS = {10: {"loss": 1.5, "val_mae": 0.25, "lr": 1e-3}, 20: {"loss": 0.75, "val_mae": 0.125, "lr": 5e-4}}


def _figure() -> Figure:
    fig = Figure(figsize=(2, 2), dpi=50)
    fig.add_subplot().plot([0, 1, 2], [0, 1, 4])
    return fig


@pytest.fixture
def run_dir(tmp_path, monkeypatch) -> Path:
    """An empty run folder runs/obstacle2d/<stamp>; the working folder is tmp_path (the default MLflow
    store lands there, never in the repo)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "true")
    path = tmp_path / "runs" / "obstacle2d" / "2026-01-01_00-00-00"
    path.mkdir(parents=True)
    return path


def _log(run_dir: Path, kinds: list[str], steps=STEPS, **kwargs) -> RunLoggers:
    with RunLoggers(run_dir, kinds, CONFIG, "obstacle2d/2026-01-01_00-00-00", **kwargs) as log:
        for step, values in steps.items():
            log.metrics(step, values)
        log.figure(max(steps), "prediction", _figure())
    return log


def _scalars(run_dir: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {tag: {e.step: e.value for e in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}, acc


def test_import_is_lazy():
    code = (
        "import sys, cnmp_cli.loggers\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('mlflow', 'tensorboard')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_unknown_kind():
    with pytest.raises(CnmpError, match=r"trainer.loggers: 'wandb' is not one of csv, tensorboard, mlflow"):
        RunLoggers(None, ["csv", "wandb"], CONFIG, "x")
    assert check_kinds(["mlflow", "csv", "mlflow"]) == ["mlflow", "csv"]
    assert check_kinds("csv,tensorboard") == ["csv", "tensorboard"]


@pytest.mark.parametrize("kind, package", [("tensorboard", "tensorboard"), ("mlflow", "mlflow-skinny")])
def test_missing_package(monkeypatch, run_dir, kind, package):
    monkeypatch.setattr(loggers, "_missing", lambda module: module == kind)
    with pytest.raises(CnmpError, match=rf"{kind} logging needs the package {package}"):
        RunLoggers(run_dir, [kind], CONFIG, "x")


def test_sqlite_store_needs_sqlalchemy(monkeypatch, run_dir):
    monkeypatch.setattr(loggers, "_missing", lambda module: module == "sqlalchemy")
    with pytest.raises(
        CnmpError, match=r"mlflow logging to sqlite:///.*mlruns.db needs the package sqlalchemy"
    ):
        check_kinds(["mlflow"])
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    assert check_kinds(["mlflow"]) == ["mlflow"]  # a server needs no database driver here


def test_csv_is_a_no_op(run_dir):
    _log(run_dir, ["csv"])
    assert list(run_dir.iterdir()) == []


def test_flatten():
    flat = flatten(CONFIG)
    assert flat["model.hidden"] == "128"
    assert flat["model.layers"] == "[128, 128]"
    assert flat["trainer.resume"] == "None"
    assert flat["task.name"] == "obstacle2d"


def test_tensorboard(run_dir):
    _log(run_dir, ["csv", "tensorboard"])
    assert list(run_dir.glob("events.out.tfevents.*"))
    scalars, acc = _scalars(run_dir)
    assert set(scalars) == {"loss", "val_mae", "lr"}
    for step, values in STEPS.items():
        for name, value in values.items():
            assert scalars[name][step] == pytest.approx(value)
    (image,) = acc.Images("prediction")
    assert image.step == 20 and image.width == 100 and image.height == 100


def test_tensorboard_resume_drops_steps_after_the_checkpoint(run_dir):
    _log(run_dir, ["tensorboard"], {10: {"loss": 2.0}, 20: {"loss": 1.0}, 30: {"loss": 0.5}})
    # resumed from the checkpoint at step 10: steps 20 and 30 are recomputed
    _log(run_dir, ["tensorboard"], {20: {"loss": 1.25}, 30: {"loss": 0.75}}, resume_step=10)
    scalars, _ = _scalars(run_dir)
    assert scalars["loss"] == pytest.approx({10: 2.0, 20: 1.25, 30: 0.75})


def test_mlflow(run_dir, tmp_path):
    from mlflow.tracking import MlflowClient

    (run_dir / "model.safetensors").write_bytes(b"weights")
    (run_dir / "model.json").write_text("{}")
    with RunLoggers(run_dir, ["csv", "mlflow"], CONFIG, "obstacle2d/2026-01-01_00-00-00") as log:
        for step, values in STEPS.items():
            log.metrics(step, values)
        log.figure(20, "prediction", _figure())
        log.artifact(run_dir / "model")  # the checkpoint stem: model.safetensors + model.json
        run_id = log.mlflow_run_id
    assert (run_dir / MLFLOW_RUN_ID).read_text().strip() == run_id
    assert (tmp_path / "mlruns.db").exists()  # the default store, in the working folder

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlruns.db'}")
    run = client.get_run(run_id)
    assert run.info.run_name == "obstacle2d/2026-01-01_00-00-00"
    assert run.info.status == "FINISHED"
    assert client.get_experiment(run.info.experiment_id).name == "obstacle2d"
    assert run.data.params["model.hidden"] == "128"
    assert run.data.params["trainer.lr"] == "0.001"
    assert run.data.params["task.name"] == "obstacle2d"
    assert run.data.tags["cnmp.run_dir"] == str(run_dir)
    for name in ("loss", "val_mae", "lr"):
        history = {m.step: m.value for m in client.get_metric_history(run_id, name)}
        assert history == pytest.approx({step: values[name] for step, values in STEPS.items()})
    top = {a.path for a in client.list_artifacts(run_id)}
    assert top == {"model.safetensors", "model.json", "figures"}
    assert [a.path for a in client.list_artifacts(run_id, "figures")] == [
        "figures/prediction_step0000020.png"
    ]
    local = Path(client.download_artifacts(run_id, "model.safetensors", str(tmp_path / "dl")))
    assert local.read_bytes() == b"weights"
    assert str(tmp_path / "mlruns") in run.info.artifact_uri  # artifacts under ./mlruns


def test_mlflow_resume_continues_the_run(run_dir, tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'elsewhere.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    with pytest.raises(KeyboardInterrupt), RunLoggers(run_dir, ["mlflow"], CONFIG, "r") as first:
        first.metrics(10, {"loss": 2.0})
        raise KeyboardInterrupt  # Ctrl-C: TrainingInterrupted is a KeyboardInterrupt
    client = MlflowClient(tracking_uri=uri)
    assert client.get_run(first.mlflow_run_id).info.status == "KILLED"

    resumed = {**CONFIG, "trainer": {**CONFIG["trainer"], "steps": 40, "resume": str(run_dir)}, "extra": 1}
    with RunLoggers(run_dir, ["mlflow"], resumed, "r", resume_step=10) as second:
        assert client.get_run(second.mlflow_run_id).info.status == "RUNNING"
        second.metrics(20, {"loss": 1.0})
    assert second.mlflow_run_id == first.mlflow_run_id
    run = client.get_run(first.mlflow_run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["trainer.steps"] == "30"  # MLflow params are immutable
    assert run.data.tags["resumed.trainer.steps"] == "40"
    assert run.data.params["extra"] == "1"
    assert [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, "loss")] == [
        (10, 2.0),
        (20, 1.0),
    ]
    assert len(client.search_runs([run.info.experiment_id])) == 1


def test_failure_marks_the_run_failed(run_dir):
    from mlflow.tracking import MlflowClient

    with pytest.raises(RuntimeError), RunLoggers(run_dir, ["mlflow", "tensorboard"], CONFIG, "r") as log:
        raise RuntimeError("diverged")
    client = MlflowClient(tracking_uri=loggers.mlflow_tracking_uri())
    assert client.get_run(log.mlflow_run_id).info.status == "FAILED"
    log.close("FINISHED")  # a second close does nothing
    assert client.get_run(log.mlflow_run_id).info.status == "FAILED"


def test_other_ranks_log_nothing(run_dir):
    log = _log(None, list(LOGGERS))
    assert log.mlflow_run_id is None
    assert list(run_dir.iterdir()) == []


def test_parallel_jobs_share_a_new_store(run_dir, tmp_path):
    """Sweep jobs that start at once on a store that does not exist yet: one creates it, all log."""
    from mlflow.tracking import MlflowClient

    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from cnmp_cli.loggers import RunLoggers\n"
        "run_dir = Path(sys.argv[1])\n"
        "run_dir.mkdir()\n"
        "with RunLoggers(run_dir, ['mlflow'], {'task': {'name': 'obstacle2d'}}, run_dir.name) as log:\n"
        "    log.metrics(1, {'loss': 1.0})\n"
    )
    jobs = [
        subprocess.Popen([sys.executable, "-c", code, str(run_dir.parent / f"job{i}")], cwd=tmp_path)
        for i in range(2)
    ]
    assert [job.wait(timeout=120) for job in jobs] == [0, 0]
    client = MlflowClient(tracking_uri=loggers.mlflow_tracking_uri())
    runs = client.search_runs([client.get_experiment_by_name("obstacle2d").experiment_id])
    assert sorted(r.info.run_name for r in runs) == ["job0", "job1"]
    assert {r.info.status for r in runs} == {"FINISHED"}


def test_a_training_logs_its_metrics_and_a_validation_figure_to_tensorboard(obstacle_file, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from cnmp_cli import compose_config, train

    overrides = [
        f"task.dataset={obstacle_file}",
        f"run_dir={tmp_path}",
        "trainer.steps=40",
        "trainer.val_every=20",
        "model.hidden=16",
        "model.latent=16",
        "trainer.loggers=[csv,tensorboard]",
    ]
    result = train(*compose_config(overrides), overrides)
    events = EventAccumulator(str(result.run_dir))
    events.Reload()
    rows = [r["val_mae"] for r in __import__("cnmp_cli.run", fromlist=["Run"]).Run(result.run_dir).metrics()]
    assert [e.value for e in events.Scalars("val_mae")] == pytest.approx(rows, rel=1e-4)  # csv: 6 digits
    assert len(events.Images("validation")) == 2
