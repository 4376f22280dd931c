"""``cnmp bench``: the benchmark suite. Every figure is timed next to its baseline in the same run, as the
median and min-max of several repeats, and written as a rich table, JSON and PNG plots.

- inference: the frozen predictor (``cnmp_cli.model.frozen``) against eager per-call torch of the same
  model (fp32, one thread, 128 wide): a 200-step trajectory from 5 observations, one control tick (add
  the current observation, query the next step), 1000 trajectories batched vs one by one, a checkpoint
  load with its SHA-256 check against one without; and the time
  against the number of observations (1-100) and of query points (10-10 000).
- training: batched, masked training against the original scheme (one demo, one target per step, Adam
  1e-4), to the validation error the original reaches after its steps; one training step with the
  trainer's fused Adam against PyTorch's per-tensor Adam; and the time to a fixed validation error against
  the number of demos.
- sim: physics steps/s; demos recorded/s of the robot tasks at 1 worker (with the share of the time spent
  in ``stepSimulation``) and at N workers against 1; an experiment's test episodes with ``--jobs`` against
  serial.
- cli: the start-up of ``cnmp --help`` and ``cnmp record --help`` in fresh processes, against importing what
  the package loaded eagerly before its names became lazy.

Run it as ``cnmp bench`` (it re-executes itself with one BLAS/OpenMP thread unless ``--threads`` says so).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from cnmp_cli.bench.figure import Figure, timed
from cnmp_cli.bench.inference import bench_inference, plot_inference
from cnmp_cli.bench.simulator import bench_sim
from cnmp_cli.bench.startup import bench_cli
from cnmp_cli.bench.training import bench_training, plot_training

__all__ = ["SUITES", "Figure", "report", "rerun_with_threads", "run", "timed", "write_markdown"]


SUITES = {"inference": bench_inference, "training": bench_training, "sim": bench_sim, "cli": bench_cli}


# --- output ----------------------------------------------------------------------------------------------
def _format(value: float, unit: str) -> str:
    if unit == "s":
        if value < 1e-3:
            return f"{value * 1e6:,.1f} µs"
        return f"{value * 1e3:,.2f} ms" if value < 1 else f"{value:,.2f} s"
    return f"{value:,.1f} {unit}"


def report(figures: list[Figure], title: str):
    """A rich table of the figures."""
    from rich.table import Table

    table = Table(title=title)
    for col in COLUMNS:
        table.add_column(col)
    for f in figures:
        table.add_row(*_cells(f.to_json()))
    return table


COLUMNS = ("figure", "median", "min-max", "baseline", "baseline median", "ratio", "note")


def _cells(f: dict) -> list[str]:
    """One figure (as in bench.json) as the cells of ``COLUMNS``."""
    base, ratio, unit = f.get("baseline_values"), f.get("ratio"), f["unit"]
    return [
        f["name"],
        _format(f["median"], unit),
        f"{_format(min(f['values']), unit)} - {_format(max(f['values']), unit)}",
        f.get("baseline", ""),
        _format(float(np.median(base)), unit) if base else "",
        f"{ratio:.1f}x" if ratio is not None and np.isfinite(ratio) else "",
        f.get("note", ""),
    ]


def rerun_with_threads(threads: int) -> int | None:
    """None when this process computes with ``threads`` threads (torch's set here); else the exit code of
    this command rerun in a process whose BLAS/OpenMP pools have that many (they are fixed at import)."""
    import os
    import subprocess
    import sys

    if os.environ.get("CNMP_BENCH_THREADS") != str(threads):
        env = {**os.environ, "CNMP_BENCH_THREADS": str(threads)}
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(threads)
        return subprocess.run([sys.executable, "-m", "cnmp_cli.cli", *sys.argv[1:]], env=env).returncode
    torch.set_num_threads(threads)
    return None


def run(suites: list[str], repeats: int, quick: bool, out: Path, console) -> dict:
    """Run the named suites, print their tables, write ``out``/bench.json and the plots."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench.json"
    try:  # the suites not run now keep their last results
        results = json.loads(path.read_text()) if path.exists() else {}
    except json.JSONDecodeError:
        results = {}
    results.update({"torch_threads": torch.get_num_threads(), "quick": quick})
    from rich.console import Console

    console = Console(width=max(console.width, 170))
    for name in suites:
        figures, curves = SUITES[name](repeats=repeats, quick=quick)
        console.print(report(figures, f"cnmp bench {name}: median and min-max of {repeats} runs"))
        results[name] = {
            "figures": [f.to_json() for f in figures],
            "curves": curves,
            "when": time.strftime("%Y-%m-%d %H:%M"),
            "repeats": repeats,
        }
        if name == "inference":
            console.print(f"wrote {plot_inference(curves, out / 'inference.png')}")
        if name == "training":
            console.print(f"wrote {plot_training(curves, out / 'training.png')}")
    path.write_text(json.dumps(results, indent=1, default=float))
    console.print(f"wrote {path}")
    console.print(f"wrote {write_markdown(results, out / 'bench.md')}")
    return results


def write_markdown(results: dict, path: Path) -> Path:
    """``bench.md``: every suite's figures from ``bench.json`` as markdown tables (what the README links)."""
    lines = [
        "# cnmp bench",
        "",
        f"torch threads: {results.get('torch_threads')}; written by `cnmp bench`.",
        "",
    ]
    for name in SUITES:
        if name not in results:
            continue
        suite = results[name]
        lines += [
            f"## {name} (`cnmp bench {name}"
            + (f" --repeats {suite['repeats']}`" if "repeats" in suite else "`")
            + (f", {suite['when']})" if "when" in suite else ")"),
            "",
            "| " + " | ".join(COLUMNS) + " |",
            "| " + " | ".join("---" for _ in COLUMNS) + " |",
        ]
        lines += ["| " + " | ".join(_cells(f)) + " |" for f in suite["figures"]]
        lines.append("")
    path.write_text("\n".join(lines))
    return path
