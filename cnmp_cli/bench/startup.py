"""``cnmp bench cli``: the start-up of ``cnmp --help`` against importing what the package once loaded
eagerly."""

from __future__ import annotations

import time

from cnmp_cli.bench.figure import Figure

# --- start-up --------------------------------------------------------------------------------------------
EAGER_IMPORTS = (  # what `cnmp --help` loaded before the package's names became lazy: the baseline
    "cnmp_cli.config, cnmp_cli.data.format, cnmp_cli.tasks, cnmp_cli.model.cnmp, cnmp_cli.predict, "
    "cnmp_cli.record, cnmp_cli.train, cnmp_cli.cli"
)


def _wall(command: list[str]) -> float:
    import subprocess
    import sys

    t0 = time.perf_counter()
    subprocess.run([sys.executable, *command], check=True, capture_output=True)
    return time.perf_counter() - t0


def bench_cli(repeats: int = 5, quick: bool = False) -> tuple[list[Figure], dict]:
    """Wall time of ``cnmp --help`` and ``cnmp record --help`` (fresh processes) against importing what the
    eager package loaded at start-up."""
    n = max(repeats, 5)
    baseline = [_wall(["-c", f"import {EAGER_IMPORTS}"]) for _ in range(n)]
    figures = [
        Figure(
            f"cnmp {args}",
            "s",
            [_wall(["-m", "cnmp_cli.cli", *args.split()]) for _ in range(n)],
            "importing the eager package (torch, numba, h5py, ...)",
            baseline,
        )
        for args in ("--help", "record --help")
    ]
    return figures, {}
