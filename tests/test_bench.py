"""The benchmark suite runs once at tiny sizes (a smoke test: the figures themselves are not asserted)."""

from __future__ import annotations

import json

from .conftest import run_cli


def test_every_benchmark_runs_once_and_writes_its_table_json_and_plots(tmp_path):
    proc = run_cli("bench", "all", "--quick", "--repeats", "1", "--out", str(tmp_path), timeout=600)
    assert proc.returncode == 0, proc.stderr
    results = json.loads((tmp_path / "bench.json").read_text())
    assert results["torch_threads"] == 1
    for suite in ("inference", "training", "sim"):
        figures = results[suite]["figures"]
        assert figures and all(f["values"] and f["median"] > 0 for f in figures)
    assert all(f["ratio"] > 0 for f in results["inference"]["figures"])
    assert "max |frozen - torch|" in results["inference"]["figures"][0]["note"]
    assert (tmp_path / "inference.png").stat().st_size > 10_000
    assert (tmp_path / "training.png").stat().st_size > 10_000
    assert "control tick" in proc.stdout
    sim = {f["name"]: f for f in results["sim"]["figures"]}
    share = sim["ur10-pick-place share of a demo's time in stepSimulation"]
    assert 0 < share["median"] < 100
    parallel = [
        f
        for name, f in sim.items()
        if name.startswith("ur10-pick-place demos/s, ") and "1 worker" not in name
    ]
    assert parallel and all(f["baseline_values"] for f in parallel)  # against 1 worker, in the same run
    table = (tmp_path / "bench.md").read_text()
    assert "## sim" in table and "share of a demo's time in stepSimulation" in table


def test_an_unknown_benchmark_suite_is_one_clear_error():
    proc = run_cli("bench", "gpu")
    assert proc.returncode == 2 and "unknown suite, expected one of inference, training, sim" in proc.stderr


def test_times_are_shown_in_a_unit_that_keeps_their_digits():
    from cnmp_cli.bench import _format

    assert [_format(v, "s") for v in (2.5e-4, 0.01004, 36.9)] == ["250.0 µs", "10.04 ms", "36.90 s"]
