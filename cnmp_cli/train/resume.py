"""``trainer.resume=RUN``: the saved config with the overrides a resume may change, and the training state
of the run's ``last`` checkpoint, each checked before any file is written."""

from __future__ import annotations

import os
from pathlib import Path

from cnmp_cli import run as run_folder
from cnmp_cli.config import Config, merge_overrides, override_value
from cnmp_cli.errors import CnmpError

RESUMABLE = (
    "trainer.steps",
    "trainer.val_every",
    "trainer.patience",
    "trainer.checkpoint_every",
    "trainer.device",
    "trainer.loggers",
)


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def resume_config(run: str, overrides: list[str]) -> tuple[Config, dict, Path, list[str]]:
    """The saved config with the resume's overrides: only ``RESUMABLE`` keys may change (the steps only
    upwards); anything else would train another model than the run holds, and is one clear error."""
    run_dir = Path(run)
    saved = run_dir / run_folder.CONFIG
    if not saved.exists() or not (run_dir / f"{run_folder.LAST}.json").exists():
        raise CnmpError(
            f"trainer.resume={run}: no {saved} and last checkpoint, expected a run folder made by cnmp train"
        )
    raw = run_folder.read_config(saved)
    rest = [o for o in overrides if not o.lstrip("+").startswith("trainer.resume=")]
    for given in (override_value(o) for o in rest if o.startswith("data=")):  # data=: the run's own file only
        if not _same_file(given, raw["task"]["dataset"]):
            raise CnmpError(
                f"trainer.resume={run}: data={given} is not the run's file {raw['task']['dataset']} "
                "(a resumed run trains on the data it started with); start a new run instead"
            )
    cfg, merged = merge_overrides(
        raw, [o for o in rest if not o.startswith("data=")], f"{saved} with overrides"
    )
    before, after = _flat(raw), _flat(merged)
    for key in sorted(set(before) | set(after)):
        old, new = before.get(key), after.get(key)
        if old == new or key in ("trainer.resume", "run_dir"):  # the run's folder is the resumed one
            continue
        if key not in RESUMABLE:
            raise CnmpError(
                f"trainer.resume={run}: {key} was {old!r}, cannot become {new!r} on resume "
                f"(a resume may change {', '.join(RESUMABLE)}); start a new run instead"
            )
        if key == "trainer.steps" and new < old:
            raise CnmpError(
                f"trainer.resume={run}: trainer.steps={new} is below the run's {old}, expected >= {old}"
            )
    return cfg, raw, run_dir, rest


def _same_file(a: str, b: str) -> bool:
    """Whether paths ``a`` and ``b`` name one existing file (however each is written)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # either is missing
        return False


def resume_info(info: dict, where: Path, steps: int) -> tuple[int, float, int, float, float]:
    """(step, best val_mae, its step, the prior's val_mae (inf: none), elapsed s) of a ``last``
    checkpoint, each checked."""
    try:
        start, best_step = info["step"], info["best_step"]
        best, elapsed = float(info["best_val_mae"]), float(info["elapsed_s"])
        prior = info.get("prior_val_mae")  # None: a network that did not start at a prior
        prior = float("inf") if prior is None else float(prior)
        float(info.get("window_loss", 0.0)), int(info.get("window_steps", 0))
    except (KeyError, TypeError, ValueError) as exc:
        raise CnmpError(f"{where}: info is not the training state cnmp train writes ({exc!r})") from None
    if type(start) is not int or type(best_step) is not int or not 0 <= best_step <= start <= steps:
        raise CnmpError(f"{where}: info.step {start!r} (best {best_step!r}), expected steps in [0, {steps}]")
    return start, best, best_step, prior, elapsed
