"""Training in other processes: a Hydra sweep (``cnmp train -m``, one training per point, in
``cnmp_cli.sweep``'s app) and distributed training (``cnmp train --nproc N``: torchrun starts this module
once per process).

    torchrun --standalone --nproc_per_node=2 -m cnmp_cli.launch task=obstacle2d trainer.steps=20000

Each process draws the same global batch and trains on its share; DistributedDataParallel averages the
gradients (gloo on CPU, nccl on GPU); rank 0 writes the run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from cnmp_cli.errors import CnmpError


def launch_sweep(overrides: list[str], config_dir: Path | None, log=print) -> int:
    """Run the sweep that ``overrides`` span (checked first: one line for a bad point); its exit code."""
    from cnmp_cli.config import user_config_dir
    from cnmp_cli.sweep import DATA, check_sweep, sweep_app_arguments

    log(f"sweep of {check_sweep(overrides, config_dir)} trainings")
    user = user_config_dir(config_dir)  # each job composes as cnmp train does (sweep.main)
    command = [sys.executable, "-m", "cnmp_cli.sweep", "-m", *sweep_app_arguments(user, overrides)]
    overrides = [DATA + o.removeprefix("data=") if o.startswith("data=") else o for o in overrides]
    return subprocess.run(command + overrides).returncode


def launch_distributed(overrides: list[str], config_dir: Path | None, nproc: int) -> int:
    """Train on ``nproc`` processes with torchrun (the config and the data checked here first, once,
    not in every process); its exit code."""
    from cnmp_cli.config import compose_config
    from cnmp_cli.data.format import load_demos

    checked, _ = compose_config(overrides, config_dir)
    if checked.trainer.batch_size % nproc:
        raise CnmpError(
            f"trainer.batch_size={checked.trainer.batch_size}: not divisible by --nproc {nproc}, "
            "expected a multiple of it"
        )
    load_demos(checked.task.dataset)  # a missing or broken file: one error here, not one per rank
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"]
    command += ["-m", "cnmp_cli.launch"] + (["--config-dir", str(config_dir)] if config_dir else [])
    return subprocess.run(command + overrides).returncode


def worker(argv: list[str]) -> int:
    """One process of distributed training: ``[--config-dir DIR] OVERRIDES...``; its exit code. Rank 0
    prints the result and writes the run folder."""
    from cnmp_cli.config import compose_config
    from cnmp_cli.train import TrainingInterrupted, train

    config_dir = None
    if argv[:1] == ["--config-dir"]:
        config_dir, argv = Path(argv[1]), argv[2:]
    try:
        cfg, raw = compose_config(argv, config_dir)
        result = train(cfg, raw, argv)
    except CnmpError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except TrainingInterrupted as exc:
        print(str(exc), file=sys.stderr)
        return exc.exit_code
    if os.environ.get("RANK", "0") == "0":
        print(
            f"best val_mae {result.best_val_mae:.4f} at {result.best_at}, {result.wall_s:.1f} s; "
            f"run: {result.run_dir}"
        )
    return 0


def _run_worker() -> None:
    """``worker`` and then leave at once with its exit code: after the run is written and the process group
    destroyed, the interpreter's teardown can still abort in torch's C++ threads ("terminate called
    without an active exception", SIGABRT), which would fail a finished run. An exception that is not an
    exit is raised as usual."""
    code = worker(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    _run_worker()
