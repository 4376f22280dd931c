"""Which demos train and which validate: the file's masks, else a seeded tenth held out (kept in the run
folder)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cnmp_cli.data.files import read_text
from cnmp_cli.data.format import DemoSet
from cnmp_cli.errors import CnmpError

VALID_SPLIT = "valid_split.json"  # the demos held out for validation when the file names none


def train_valid_demos(demos: DemoSet, seed: int, run_dir: Path | None, log) -> tuple[list, list]:
    """Training and validation demos: the file's masks; with no ``/mask/valid`` at all, a seeded tenth of
    the demos (at least one) held out and its names kept in the run folder (reused on resume); with an
    empty one (recorded with --n-valid 0), the training demos, as the notice says. The demos of
    ``/mask/test`` are neither."""
    test = set(demos.masks.get("test", []))
    if test:
        log(
            f"note: {demos.path} holds {len(test)} test demos (/mask/test); they are neither trained nor "
            "validated on"
        )
    usable = [d for d in demos.demos if d.name not in test]
    if "train" in demos.masks and not demos.masks["train"] and usable:  # (a file of test demos: below)
        raise CnmpError(f"{demos.path}: /mask/train is empty, expected the demos to train on")
    if "valid" in demos.masks:
        valid = [d for d in demos.split("valid") if d.name not in test]
        train_demos = [d for d in demos.split("train") or demos.demos if d.name not in test]
        if not train_demos:
            raise CnmpError(f"{demos.path}: holds no training demos (only test ones)")
        if not valid:
            log(f"note: {demos.path} has no validation demos; the training demos pick the best checkpoint")
        return train_demos, valid or train_demos
    pool = [d for d in demos.split("train") if d.name not in test]
    if not pool:
        raise CnmpError(f"{demos.path}: holds no training demos (only test ones)")
    file = run_dir / VALID_SPLIT if run_dir is not None else None
    if file is not None and file.exists():
        try:
            names = set(json.loads(read_text(file, "the demo names cnmp train holds out")))
        except (json.JSONDecodeError, TypeError, RecursionError) as exc:
            raise CnmpError(f"{file}: not the list of demo names cnmp train writes ({exc})") from None
    else:
        if len(pool) < 2:
            log(f"note: {demos.path} has one demo and no /mask/valid; it is trained and validated on")
            return pool, pool
        count = max(1, len(pool) // 10)
        names = {pool[i].name for i in np.random.default_rng(seed).choice(len(pool), count, replace=False)}
        if file is not None:
            file.write_text(json.dumps(sorted(names)))
        log(f"note: {demos.path} has no /mask/valid; {len(names)} demos held out for validation ({file})")
    return [d for d in pool if d.name not in names], [d for d in usable if d.name in names]
