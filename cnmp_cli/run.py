"""The run folder's one owner: ``cnmp train`` creates it (``new_run_dir``) and writes its metrics and
overrides here (``MetricsLog``, ``record_overrides``), a resume reads them back checked (``read_config``,
``overrides_history``, ``metrics_rows``), and every command that reads a run (predict, execute, export,
reproduce --run, bench) reads its config, dataset, task and metrics through ``Run``. The checkpoints are
``cnmp_cli.model.checkpoint``'s."""

from __future__ import annotations

import csv
import shutil
from datetime import datetime
from functools import cached_property
from pathlib import Path

from cnmp_cli.data.files import read_text
from cnmp_cli.errors import CnmpError

CONFIG = "config.yaml"  # the resolved config (what the run was trained with)
OVERRIDES = "overrides.yaml"
METRICS = "metrics.csv"
METRIC_COLUMNS = ["step", "loss", "val_mae", "elapsed_s"]  # its columns
BEST = "model"  # model.safetensors + model.json
LAST = "last"  # last.safetensors + last.json (with the optimizer and RNG state)


def find_run(run: str | Path) -> Path:
    """The run folder ``run``, or the newest run under it (``runs/obstacle2d`` -> its latest run)."""
    path = Path(run)
    if (path / f"{BEST}.json").exists():
        return path
    candidates = (
        sorted(path.glob(f"**/{BEST}.json"), key=lambda p: p.stat().st_mtime) if path.is_dir() else []
    )
    if not candidates:
        raise CnmpError(
            f"{path}: no trained model here (model.json), expected a run folder made by cnmp train"
        )
    return candidates[-1].parent


def read_config(file: Path) -> dict:
    """A run's ``config.yaml``, checked: YAML text holding a mapping with a task section."""
    import yaml

    if not file.exists():
        raise CnmpError(f"{file}: missing, expected the config written by cnmp train")
    try:
        raw = yaml.safe_load(read_text(file, "the config cnmp train writes"))
    except yaml.YAMLError as exc:
        raise CnmpError(f"{file}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(raw, dict) or not isinstance(raw.get("task"), dict):
        raise CnmpError(f"{file}: not a cnmp run config (no task section)")
    return raw


class Run:
    """A run folder (or the newest run under a folder of runs)."""

    def __init__(self, path: str | Path) -> None:
        self.path = find_run(path)

    @cached_property
    def config(self) -> dict:
        """The resolved config the run was trained with (``config.yaml``)."""
        return read_config(self.path / CONFIG)

    @property
    def task(self) -> str:
        return str(self.config["task"]["name"])

    @property
    def dataset(self) -> Path:
        return Path(self.config["task"]["dataset"])

    def metrics(self) -> list[dict[str, float]]:
        """The rows of ``metrics.csv``: step, loss, val_mae, elapsed_s."""
        file = self.path / METRICS
        if not file.exists():
            return []
        try:
            with file.open(encoding="utf-8") as fh:
                return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]
        except (UnicodeDecodeError, ValueError, TypeError, csv.Error) as exc:
            raise CnmpError(f"{file}: not the metrics.csv cnmp train writes ({exc})") from None

    def last(self, device: str = "cpu"):
        """The latest training state: (model, spec, info, state) of ``last``."""
        from cnmp_cli.model.checkpoint import load_checkpoint

        return load_checkpoint(self.path / LAST, device=device)


# --- written by cnmp train ------------------------------------------------------------------------------
class MetricsLog:
    """``metrics.csv``, appended row by row and flushed (``None``: a rank that writes nothing)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.fh = None

    def __enter__(self) -> MetricsLog:
        if self.path is not None:
            new_file = not self.path.exists()
            self.fh = self.path.open("a", newline="")
            self.writer = csv.DictWriter(self.fh, METRIC_COLUMNS)
            if new_file:
                self.writer.writeheader()
        return self

    def write(self, step: int, loss: float, val: float, elapsed: float) -> None:
        if self.fh is None:
            return
        self.writer.writerow(
            {"step": step, "loss": f"{loss:.6g}", "val_mae": f"{val:.6g}", "elapsed_s": f"{elapsed:.3f}"}
        )
        self.fh.flush()

    def __exit__(self, *exc) -> None:
        if self.fh is not None:
            self.fh.close()


def new_run_dir(root: str | Path, task: str) -> tuple[Path, Path]:
    """A new folder ``run_dir/<task>/<stamp>``, and the topmost folder this call made (what a failure
    before the first checkpoint removes: nothing of it stays behind)."""
    stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    parent = Path(root) / task
    made = None
    for folder in (parent, *parent.parents):
        if folder.exists():
            break
        made = folder
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CnmpError(f"run_dir={root}: cannot create {parent} ({exc.strerror})") from None
    for suffix in range(10_000):  # parallel sweep jobs may start in the same second: first mkdir wins
        run_dir = parent / (stamp if suffix == 0 else f"{stamp}_{suffix}")
        try:
            run_dir.mkdir()
            return run_dir, made or run_dir
        except FileExistsError:
            continue
    raise CnmpError(f"{parent}: could not create a new run folder")


def remove_new_run_dir(run_dir: Path, made: Path) -> None:
    """Remove ``run_dir`` and the folders above it up to ``made`` that are still empty (another job may
    have filed a run in one of them meanwhile: that one stays)."""
    shutil.rmtree(run_dir, ignore_errors=True)
    folder = run_dir.parent
    while made != run_dir and folder.is_relative_to(made):
        try:
            folder.rmdir()
        except OSError:
            return
        if folder == made:
            return
        folder = folder.parent


def overrides_history(run_dir: Path) -> list[dict]:
    """``overrides.yaml``'s history of each start, [{step, overrides}] (an older run's plain list is its
    first entry), or one error line."""
    path = run_dir / OVERRIDES
    if not path.exists():
        return []
    import yaml

    try:
        history = yaml.safe_load(read_text(path, "the overrides cnmp train writes")) or []
    except yaml.YAMLError as exc:
        raise CnmpError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(history, list):
        raise CnmpError(f"{path}: holds {type(history).__name__}, expected a list of starts")
    if history and not isinstance(history[0], dict):
        history = [{"step": 0, "overrides": history}]
    return history


def record_overrides(run_dir: Path, step: int, overrides: list[str], history: list | None = None) -> None:
    """Append this start to ``overrides.yaml`` (``history``: as ``overrides_history`` read it)."""
    import yaml

    history = overrides_history(run_dir) if history is None else history
    history.append({"step": step, "overrides": list(overrides)})
    (run_dir / OVERRIDES).write_text(yaml.safe_dump(history, sort_keys=False))


def metrics_rows(path: Path, step: int) -> list[dict]:
    """The rows of ``metrics.csv`` up to the checkpoint at ``step`` (later ones are recomputed on resume),
    or one error line when it is not the file cnmp train writes."""
    if not path.exists():
        return []
    try:
        with path.open(encoding="utf-8", newline="") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
            if reader.fieldnames != METRIC_COLUMNS:
                raise ValueError(f"columns {reader.fieldnames}")
            return [r for r in rows if int(r["step"]) <= step]
    except (UnicodeDecodeError, ValueError, TypeError, csv.Error) as exc:
        raise CnmpError(f"{path}: not the metrics.csv cnmp train writes ({exc})") from None


def write_metrics(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, METRIC_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
