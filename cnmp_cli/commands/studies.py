"""The lab's commands and the exports: ``cnmp reproduce`` (the thesis's experiments), ``cnmp lever-up``
(chapter 3), ``cnmp bench`` (benchmarks) and ``cnmp export`` (a trained model to torch.export or ONNX)."""

from __future__ import annotations

from pathlib import Path

import typer

from cnmp_cli.commands.common import app, console
from cnmp_cli.errors import CnmpError, require_extra


@app.command()
def reproduce(
    experiments: list[str] = typer.Argument(
        None,
        help="all, or any of: obstacle2d rooms ur10-visual ur10-pick-place ur10-containers "
        "tanh-blend lever-up",
    ),
    quick: bool = typer.Option(False, "--quick", help="small settings: every experiment in a few minutes"),
    out: Path = typer.Option(
        Path("reports"), "--out", help="folder for <experiment>/report.md and README.md"
    ),
    seed: int = typer.Option(0, "--seed", help="recordings and test draws, and the first training seed"),
    seeds: int | None = typer.Option(
        None,
        "--seeds",
        help="models trained per experiment, from seeds --seed.. (default 3; --quick, --run: 1)",
    ),
    run: Path | None = typer.Option(
        None, "--run", help="evaluate this run folder instead of training (one experiment)"
    ),
    force: bool = typer.Option(False, "--force", help="write into an --out folder that holds other files"),
    jobs: str = typer.Option(
        "1",
        "--jobs",
        help="side by side: the seeds' trainings and the experiments, recordings' demos, test episodes "
        "(N >= 1, or 'auto')",
    ),
    backend: str = typer.Option("loky", "--backend", help="where those jobs run: loky (local) or ray"),
    launcher: str = typer.Option(
        "local", "--launcher", help="where trainings run: local, slurm or submitit-local (submitit)"
    ),
    summary: bool = typer.Option(
        False, "--summary", help="only rewrite --out's README.md table from its summary.json and print it"
    ),
    variant: str = typer.Option(
        "default",
        "--variant",
        help="the CNMP trained: default; thesis (the thesis's network); or the default less one departure, "
        "e.g. no-beta-nll (an unknown name lists them all)",
    ),
) -> None:
    """The thesis's experiments against ProMP, DMP and GMR: data, training, evaluation, one report each."""
    from cnmp_cli.experiments import reproduce as reproduce_all
    from cnmp_cli.experiments import resolve_seeds, rewrite_summary
    from cnmp_cli.experiments.variants import resolve_variant
    from cnmp_cli.outputs import REPORTS, claim

    if summary:
        if experiments:
            raise CnmpError(f"--summary: rewrites the whole table of {out}, expected no experiment names")
        path = rewrite_summary(out)
        console.print(path.read_text(), markup=False, highlight=False, soft_wrap=True)
        return
    require_extra("reproduce", "cnmp reproduce")
    from cnmp_cli.parallel import check_backend, check_launcher, resolve_workers

    if seed < 0:
        raise CnmpError(f"--seed {seed}: expected a seed >= 0")
    seeds = resolve_seeds(seeds, quick, run)
    resolve_variant(variant)
    jobs, backend, launcher = (
        resolve_workers(jobs, "--jobs"),
        check_backend(backend),
        check_launcher(launcher),
    )
    if not force:
        claim(out, REPORTS)

    path = reproduce_all(
        list(experiments or ["all"]),
        out,
        quick,
        seed,
        log=console.print,
        run=run,
        jobs=jobs,
        backend=backend,
        launcher=launcher,
        seeds=seeds,
        variant=variant,
    )
    console.print(f"wrote [bold]{path}[/bold]")


@app.command("lever-up")
def lever_up(
    data: Path = typer.Argument(Path("datasets/lever-up.h5"), help="a file made by cnmp record lever-up"),
    out: Path = typer.Option(Path("reports/lever-up"), "--out", help="folder for report.md and the PNGs"),
    quick: bool = typer.Option(False, "--quick", help="3 points of the learning curve instead of 5"),
    seed: int = typer.Option(0, "--seed", help="splits and learner initialization"),
) -> None:
    """Thesis ch. 3: predict the lever-up support corners with ForcePose vs shape-context features."""
    require_extra("reproduce", "cnmp lever-up")
    from cnmp_cli.leverup import write_report

    console.print(f"wrote [bold]{write_report(data, out, quick, seed)}[/bold]")


@app.command()
def export(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    out: Path = typer.Option(
        ..., "--out", help="the file to write: .pt2 (torch.export) or .onnx; a .json beside it"
    ),
    force: bool = typer.Option(False, "--force", help="replace a .json beside it of another kind"),
) -> None:
    """Export a trained model to torch.export or ONNX (network units; the .json holds the normalization)."""
    from cnmp_cli.model.export import check_export_path, export_program
    from cnmp_cli.outputs import check_writable, claim_export
    from cnmp_cli.predict import Predictor

    check_export_path(out)
    check_writable(out, "--out")
    if out.suffix == ".onnx":
        require_extra("onnx", "cnmp export --out .onnx")
    claim_export(out, force)
    predictor = Predictor.load(run)
    claim_export(out, force, remove=True)
    path = export_program(predictor.model, predictor.spec, out)
    console.print(f"wrote [bold]{path}[/bold] and {out.with_suffix('.json')}")


@app.command()
def bench(
    suite: str = typer.Argument(
        "all", help="inference | training | sim | cli | all, or generality (not in all)"
    ),
    repeats: int = typer.Option(7, "--repeats", min=1, help="timed repeats per figure (median, min-max)"),
    quick: bool = typer.Option(False, "--quick", help="tiny sizes: a smoke run, not figures to quote"),
    out: Path = typer.Option(Path("benchmarks/results"), "--out", help="folder for bench.json and the PNGs"),
    threads: int = typer.Option(1, "--threads", min=1, help="torch / BLAS / OpenMP threads"),
    seeds: int = typer.Option(3, "--seeds", min=1, help="generality: CNMPs trained per set"),
    jobs: str = typer.Option("1", "--jobs", help="generality: trainings side by side (N >= 1, or 'auto')"),
    override: list[str] = typer.Option(
        [], "--override", help="generality: a Hydra override of every training, e.g. trainer.patience=4"
    ),
    split: str = typer.Option(
        "both", "--split", help="generality: valid (to choose defaults; no test demo is read) | both"
    ),
    reference: bool = typer.Option(
        True, "--reference/--no-reference", help="generality: the thesis's network beside the defaults"
    ),
) -> None:
    """Benchmarks, each timed next to its baseline in the same run: a table, JSON and plots; generality:
    the packaged defaults on the development suite against every baseline (generality.md)."""
    from cnmp_cli.bench import SUITES, rerun_with_threads, run
    from cnmp_cli.parallel import resolve_workers

    if suite != "all" and suite != "generality" and suite not in SUITES:
        raise CnmpError(
            f"bench {suite}: unknown suite, expected one of {', '.join(SUITES)}, all or generality"
        )
    if split not in ("valid", "both"):
        raise CnmpError(f"--split {split}: expected valid or both")
    workers = resolve_workers(jobs, "--jobs")
    code = rerun_with_threads(threads)  # thread pools are fixed at import: a fresh process if need be
    if code is not None:
        raise typer.Exit(code)
    if suite == "generality":
        from cnmp_cli.bench.generality import bench_generality

        splits = ("valid",) if split == "valid" else ("valid", "test")
        bench_generality(out, seeds, quick, workers, override, splits, console.print, reference)
        console.print((out / "generality.md").read_text(), markup=False, highlight=False, soft_wrap=True)
        console.print(f"wrote [bold]{out / 'generality.md'}[/bold] and generality.json")
        return
    run(list(SUITES) if suite == "all" else [suite], repeats, quick, out, console)
