"""The per-process entry point of distributed training, for torchrun:

    torchrun --standalone --nproc_per_node=2 -m cnmp_cli.ddp task=obstacle2d trainer.steps=20000

(``cnmp train --nproc 2 ...`` runs exactly this.) Each process draws the same global batch and trains on
its share; DistributedDataParallel averages the gradients (gloo on CPU, nccl on GPU); rank 0 writes the run.
"""

import os
import sys

from cnmp_cli.train import main


def run() -> None:
    """``main`` and then leave at once with its exit code: after the run is written and the process group
    destroyed, the interpreter's teardown can still abort in torch's C++ threads ("terminate called
    without an active exception", SIGABRT), which would fail a finished run. An exception that is not an
    exit is raised as usual."""
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
