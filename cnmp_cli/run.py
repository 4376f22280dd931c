"""A run folder written by ``cnmp train``: its config, dataset, task, metrics and checkpoints, read in one
place for every command that reads a run (predict, execute, export, reproduce --run, bench)."""

from __future__ import annotations

import csv
from functools import cached_property
from pathlib import Path

from cnmp_cli.errors import CnmpError

CONFIG = "config.yaml"  # the resolved config (what the run was trained with)
OVERRIDES = "overrides.yaml"
METRICS = "metrics.csv"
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

    from cnmp_cli.data.files import read_text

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
