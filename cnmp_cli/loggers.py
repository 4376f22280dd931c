"""Experiment loggers for ``cnmp train``: TensorBoard and MLflow beside the run folder's ``metrics.csv``.

``RunLoggers(run_dir, kinds, config, run_name)`` is a context manager that the training loop feeds with
``metrics(step, values)`` at each validation, ``figure(step, name, fig)`` for matplotlib figures and
``artifact(path)`` for the checkpoint; leaving the ``with`` block closes every backend with the run's
status (FINISHED, KILLED on Ctrl-C/SIGTERM, FAILED on any other exception).

Kinds (``LOGGERS``):

- ``csv``: ``metrics.csv`` in the run folder. ``run.py`` writes it (``MetricsLog``), so here it
  is accepted and does nothing.
- ``tensorboard``: event files in ``run_dir`` itself, so ``tensorboard --logdir runs`` lists every run
  (needs the package ``tensorboard``; written through ``torch.utils.tensorboard.SummaryWriter``).
- ``mlflow``: one MLflow run per training, in the experiment named after the task (needs
  ``mlflow-skinny`` or ``mlflow``). The store is ``MLFLOW_TRACKING_URI`` when set, else a local one in
  the working folder: ``sqlite:///mlruns.db`` with artifacts under ``mlruns/``. (MLflow 3 refuses the
  old ``./mlruns`` file store unless ``MLFLOW_ALLOW_FILE_STORE=true``; the sqlite store needs the
  packages ``sqlalchemy`` and ``alembic``, which ``mlflow`` brings and ``mlflow-skinny`` does not.)
  The MLflow run id is kept in ``run_dir/mlflow_run_id`` so that a resumed training continues the same
  MLflow run.

Nothing here imports tensorboard or mlflow until a kind that needs it is opened.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cnmp_cli.errors import CnmpError

LOGGERS = ("csv", "tensorboard", "mlflow")
STATUSES = ("FINISHED", "FAILED", "KILLED")
MLFLOW_RUN_ID = "mlflow_run_id"  # in the run folder: the MLflow run that a resume continues
DEFAULT_MLFLOW_DB = "mlruns.db"  # sqlite:///mlruns.db in the working folder
DEFAULT_MLFLOW_ARTIFACTS = "mlruns"  # and its artifacts under mlruns/

_log = logging.getLogger(__name__)

# what each kind imports, and the pip package that provides it
_NEEDS = {
    "tensorboard": [("tensorboard", "tensorboard")],
    "mlflow": [("mlflow", "mlflow-skinny (or mlflow)")],
}
_MLFLOW_DB_NEEDS = [("sqlalchemy", "sqlalchemy"), ("alembic", "alembic")]
_DB_SCHEMES = ("sqlite", "mysql", "postgresql", "mssql")
_MAX_PARAM_LENGTH = 6000  # MLflow's limit on a param value
_BATCH = 100  # MLflow's limit on params per log_batch call


def _missing(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is None
    except (ImportError, ValueError):
        return True


def mlflow_tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` when set, else ``sqlite:///<cwd>/mlruns.db`` (absolute, so a later chdir
    does not move it)."""
    uri = os.environ.get("MLFLOW_TRACKING_URI", "").strip()
    return uri or f"sqlite:///{Path(DEFAULT_MLFLOW_DB).resolve()}"


def check_kinds(kinds: Iterable[str], key: str = "trainer.loggers") -> list[str]:
    """``kinds`` without duplicates, or a CnmpError naming the first unknown kind or missing package.

    Cheap (no backend is imported), so it can run before training starts."""
    if isinstance(kinds, str):
        kinds = [k for k in kinds.replace(",", " ").split() if k]
    out: list[str] = []
    for kind in kinds:
        if kind not in LOGGERS:
            raise CnmpError(f"{key}: {kind!r} is not one of {', '.join(LOGGERS)}")
        if kind in out:
            continue
        needs = list(_NEEDS.get(kind, []))
        if kind == "mlflow" and mlflow_tracking_uri().split(":", 1)[0].split("+", 1)[0] in _DB_SCHEMES:
            needs += _MLFLOW_DB_NEEDS
        for module, package in needs:
            if _missing(module):
                what = f"{kind} logging" if module == kind else f"{kind} logging to {mlflow_tracking_uri()}"
                raise CnmpError(
                    f"{key}: {what} needs the package {package}; "
                    f"install it (pip install {package.split()[0]}) or drop {kind!r}"
                )
        out.append(kind)
    return out


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{"model": {"hidden": 128}}`` -> ``{"model.hidden": "128"}`` (lists and None as their str)."""
    flat: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = str(value)[:_MAX_PARAM_LENGTH]
    return flat


def _artifact_files(path: Path) -> list[Path]:
    """``path`` itself (a file or folder), or the files ``path.*`` when ``path`` is a checkpoint stem like
    ``run_dir/model`` (model.safetensors + model.json)."""
    path = Path(path)
    if path.exists():
        return [path]
    files = sorted(p for p in path.parent.glob(f"{path.name}.*") if p.is_file())
    if not files:
        raise FileNotFoundError(f"{path}: no such file, folder or checkpoint ({path.name}.*)")
    return files


class _TensorBoard:
    def __init__(self, run_dir: Path, resume_step: int | None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        # purge_step: on resume, TensorBoard hides what an earlier writer logged after the checkpoint
        purge = resume_step + 1 if resume_step else None
        self.writer = SummaryWriter(log_dir=str(run_dir), purge_step=purge, flush_secs=30)

    def metrics(self, step: int, values: Mapping[str, float]) -> None:
        for name, value in values.items():
            self.writer.add_scalar(name, float(value), global_step=step)
        self.writer.flush()

    def figure(self, step: int, name: str, fig) -> None:
        self.writer.add_figure(name, fig, global_step=step, close=False)
        self.writer.flush()

    def artifact(self, path: Path) -> None:
        pass  # TensorBoard has no artifacts; the files stay in the run folder

    def close(self, status: str) -> None:
        self.writer.close()


@contextmanager
def _sqlite_lock(uri: str) -> Iterator[None]:
    """Hold ``<db>.lock`` while a process opens a sqlite store: MLflow creates and migrates its tables on
    first use, and two processes doing so at once fail."""
    if not uri.startswith("sqlite:///") or uri == "sqlite:///:memory:":
        yield
        return
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    lock = Path(uri.removeprefix("sqlite:///") + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with lock.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class _MLflow:
    def __init__(self, run_dir: Path, config: Mapping[str, Any], run_name: str, experiment: str) -> None:
        from mlflow.tracking import MlflowClient

        self.uri = mlflow_tracking_uri()
        default_store = not os.environ.get("MLFLOW_TRACKING_URI", "").strip()
        try:
            with _sqlite_lock(self.uri):  # parallel sweep jobs: one creates the tables, the others wait
                self.client = MlflowClient(tracking_uri=self.uri)
                exp_id = self._experiment(experiment, default_store)
                self.run_id = self._run(run_dir, exp_id, run_name, config)
        except CnmpError:
            raise
        except Exception as exc:  # a bad URI, an unreachable server, a locked database
            raise CnmpError(f"mlflow logging to {self.uri}: {type(exc).__name__}: {exc}") from exc

    def _experiment(self, name: str, default_store: bool) -> str:
        from mlflow.exceptions import MlflowException

        exp = self.client.get_experiment_by_name(name)
        if exp is not None:
            if exp.lifecycle_stage == "deleted":
                self.client.restore_experiment(exp.experiment_id)
            return exp.experiment_id
        location = Path(DEFAULT_MLFLOW_ARTIFACTS).resolve().as_uri() if default_store else None
        try:
            return self.client.create_experiment(name, artifact_location=location)
        except MlflowException:  # a parallel sweep job created it first
            exp = self.client.get_experiment_by_name(name)
            if exp is None:
                raise
            return exp.experiment_id

    def _run(self, run_dir: Path, exp_id: str, run_name: str, config: Mapping[str, Any]) -> str:
        from mlflow.entities import RunTag

        id_file = run_dir / MLFLOW_RUN_ID
        params = flatten(config)
        run = None
        if id_file.exists():
            run_id = id_file.read_text().strip()
            try:
                run = self.client.get_run(run_id)
            except Exception:  # made in another store: start a new MLflow run for this folder
                _log.warning("%s: MLflow run %s is not in %s; starting a new one", id_file, run_id, self.uri)
        if run is not None and run.info.lifecycle_stage != "deleted":
            self.client.update_run(run.info.run_id, status="RUNNING")
            old = run.data.params
            # params cannot change in MLflow: new keys become params, changed ones tags resumed.<key>
            new = {k: v for k, v in params.items() if k not in old}
            changed = {f"resumed.{k}": v for k, v in params.items() if k in old and old[k] != v}
            self._log_params(run.info.run_id, new)
            tags = [RunTag(k, v) for k, v in changed.items()]
            for i in range(0, len(tags), _BATCH):
                self.client.log_batch(run.info.run_id, tags=tags[i : i + _BATCH])
            return run.info.run_id
        run = self.client.create_run(
            exp_id, run_name=run_name, tags={"cnmp.run_dir": str(Path(run_dir).resolve())}
        )
        id_file.write_text(run.info.run_id + "\n")
        self._log_params(run.info.run_id, params)
        return run.info.run_id

    def _log_params(self, run_id: str, params: Mapping[str, str]) -> None:
        from mlflow.entities import Param

        items = [Param(k, v) for k, v in params.items()]
        for i in range(0, len(items), _BATCH):
            self.client.log_batch(run_id, params=items[i : i + _BATCH])

    def metrics(self, step: int, values: Mapping[str, float]) -> None:
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.client.log_batch(
            self.run_id, metrics=[Metric(k, float(v), now, int(step)) for k, v in values.items()]
        )

    def figure(self, step: int, name: str, fig) -> None:
        self.client.log_figure(self.run_id, fig, f"figures/{name}_step{int(step):07d}.png")

    def artifact(self, path: Path) -> None:
        for p in _artifact_files(path):
            if p.is_dir():
                self.client.log_artifacts(self.run_id, str(p), artifact_path=p.name)
            else:
                self.client.log_artifact(self.run_id, str(p))

    def close(self, status: str) -> None:
        self.client.set_terminated(self.run_id, status=status)


class RunLoggers:
    """The experiment loggers of one training run (see the module doc for what each kind writes).

    ``run_dir``: the run folder (``None``: a DDP rank other than 0, which validates ``kinds`` and logs
    nothing). ``config``: the resolved config, logged to MLflow flattened (``model.hidden``).
    ``run_name``: the MLflow run's name. ``experiment``: the MLflow experiment (default: the config's
    ``task.name``, else the run folder's parent's name). ``resume_step``: the checkpoint step a resumed
    training starts from (TensorBoard then drops what was logged after it).
    """

    def __init__(
        self,
        run_dir: Path | None,
        kinds: Iterable[str],
        config: Mapping[str, Any],
        run_name: str,
        *,
        experiment: str | None = None,
        resume_step: int | None = None,
    ) -> None:
        self.kinds = check_kinds(kinds)
        self.run_dir = None if run_dir is None else Path(run_dir)
        self._backends: list[Any] = []
        self._closed = False
        if self.run_dir is None:
            return
        task = config.get("task") if isinstance(config, Mapping) else None
        task_name = task.get("name") if isinstance(task, Mapping) else None
        experiment = experiment or task_name or self.run_dir.parent.name
        try:
            for kind in self.kinds:
                if kind == "tensorboard":
                    self._backends.append(_TensorBoard(self.run_dir, resume_step))
                elif kind == "mlflow":
                    self._backends.append(_MLflow(self.run_dir, config, run_name, str(experiment)))
        except BaseException:
            self.close("FAILED")
            raise

    @property
    def draws(self) -> bool:
        """Whether a backend takes figures (TensorBoard or MLflow)."""
        return bool(self._backends)

    @property
    def mlflow_run_id(self) -> str | None:
        return next((b.run_id for b in self._backends if isinstance(b, _MLflow)), None)

    def __enter__(self) -> RunLoggers:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close("FINISHED")
        elif issubclass(exc_type, KeyboardInterrupt):  # also train.TrainingInterrupted
            self.close("KILLED")
        else:
            self.close("FAILED")

    def metrics(self, step: int, values: Mapping[str, float]) -> None:
        """Log scalars at ``step`` (e.g. loss, val_mae, lr, elapsed_s) to every backend."""
        for backend in self._backends:
            backend.metrics(step, values)

    def figure(self, step: int, name: str, fig) -> None:
        """Log a matplotlib figure (not closed here): TensorBoard image ``name``, MLflow artifact
        ``figures/<name>_step<step>.png``."""
        for backend in self._backends:
            backend.figure(step, name, fig)

    def artifact(self, path: Path) -> None:
        """Upload a file, a folder, or a checkpoint stem (``run_dir/model`` -> model.safetensors and
        model.json) to MLflow; TensorBoard ignores it."""
        for backend in self._backends:
            backend.artifact(path)

    def close(self, status: str = "FINISHED") -> None:
        """End every backend once (later calls do nothing); ``status``: FINISHED, FAILED or KILLED."""
        if status not in STATUSES:
            raise ValueError(f"status {status!r} is not one of {', '.join(STATUSES)}")
        if self._closed:
            return
        self._closed = True
        errors = []
        for backend in self._backends:
            try:
                backend.close(status)
            except Exception as exc:  # close the others anyway
                errors.append(exc)
        if errors:
            raise errors[0]
