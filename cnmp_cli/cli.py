"""The ``cnmp`` command line: one thin function per subcommand over the library of the same names."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cnmp_cli.errors import CnmpError
from cnmp_cli.tasks import LEVER_UP, task_names

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Conditional Neural Movement Primitives: record -> train -> predict.",
)
console = Console()
err_console = Console(stderr=True)


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
    )


def _task_args(items: list[str]) -> dict:
    import yaml

    args = {}
    for item in items:
        if "=" not in item:
            raise CnmpError(f"--arg {item}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        args[key] = yaml.safe_load(value)
    return args


@app.command()
def record(
    task: str = typer.Argument(..., help=", ".join(task_names() + [LEVER_UP])),
    n_demos: int | None = typer.Option(
        None, "--n-demos", min=1, help="training demos (task default if unset)"
    ),
    n_valid: int | None = typer.Option(None, "--n-valid", min=0, help="validation demos (task default)"),
    steps: int | None = typer.Option(None, "--steps", min=2, help="samples per demo (task default)"),
    seed: int = typer.Option(0, "--seed"),
    out: Path | None = typer.Option(None, "--out", help="HDF5 file (default datasets/<task>.h5)"),
    arg: list[str] = typer.Option([], "--arg", help="generator argument KEY=VALUE, repeatable"),
    commit_every: float = typer.Option(1.0, "--commit-every", min=0, help="seconds between commits to disk"),
    render: Path | None = typer.Option(None, "--render", help="write a GIF of the first demo (ur10-* tasks)"),
    n_shapes: int = typer.Option(100, "--n-shapes", min=1, help="lever-up only: random shapes to simulate"),
) -> None:
    """Record demonstrations of a task into an HDF5 file (an interrupted run resumes when repeated).

    ``lever-up`` (thesis ch. 3) records lever-up experiments on random prisms instead of demos."""
    from cnmp_cli.record import record as record_demos

    out = out or Path("datasets") / f"{task}.h5"
    with _progress() as progress:
        bar = progress.add_task(f"record {task}", total=None, info="")

        def on_demo(done: int, total: int) -> None:
            progress.update(bar, completed=done, total=total)

        try:
            report = record_demos(
                task,
                out,
                n_demos,
                n_valid,
                steps,
                seed,
                _task_args(arg),
                on_demo,
                commit_every,
                render,
                n_shapes,
            )
        except KeyboardInterrupt:
            err_console.print(f"interrupted; {out} holds the complete demos; run the same command to resume")
            raise typer.Exit(130) from None
    rate = report.recorded / report.seconds if report.seconds > 0 else 0.0
    console.print(
        f"wrote [bold]{report.path}[/bold]: {report.recorded} {report.unit} in {report.seconds:.1f} s "
        f"({rate:.2f} {report.unit}/s); expert succeeded {report.successes}/{report.attempts} before retries"
    )
    if report.render:
        console.print(f"wrote [bold]{report.render}[/bold]")


@app.command()
def inspect(file: Path = typer.Argument(..., help="HDF5 demonstration file")) -> None:
    """Show a file's channels, demos, lengths, value ranges, params and masks."""
    import numpy as np

    from cnmp_cli.data.format import load_demos

    demos = load_demos(file)
    head = Table(title=f"{file}  ({len(demos.demos)} demos, task {demos.task.get('name', '?')})")
    for col in ("channel", "role", "dim", "min", "max"):
        head.add_column(col)
    for c in demos.channels:
        if not demos.demos:
            head.add_row(c.name, c.role, str(c.shape or c.dim), "", "")
            continue
        if c.role == "param":
            values = np.stack([d.params for d in demos.demos])
        else:
            values = np.concatenate([d.obs[c.name].reshape(d.num_samples, -1) for d in demos.demos])
        head.add_row(c.name, c.role, str(c.shape or c.dim), f"{values.min():.4g}", f"{values.max():.4g}")
    console.print(head)
    split_of = {n: k for k, names in demos.masks.items() for n in names}
    table = Table(title="demos")
    for col in ("demo", "mask", "samples", "t (s)", "params", "actions"):
        table.add_column(col)
    shown = 20
    for d in demos.demos[:shown]:
        params = np.array2string(d.params, precision=3) if d.params is not None else ""
        table.add_row(
            d.name,
            split_of.get(d.name, ""),
            str(d.num_samples),
            f"{d.t[0]:.3g}..{d.t[-1]:.3g}",
            params,
            str(d.actions.shape[1]) if d.actions is not None else "",
        )
    console.print(table)
    if len(demos.demos) > shown:
        console.print(f"... and {len(demos.demos) - shown} more demos")
    console.print("masks: " + ", ".join(f"{k} ({len(v)})" for k, v in demos.masks.items()))


@app.command(context_settings={"allow_extra_args": False})
def train(
    overrides: list[str] = typer.Argument(None, help="Hydra overrides, e.g. task=rooms model.hidden=256"),
    config_dir: Path | None = typer.Option(None, "--config-dir", help="a config folder instead of conf/"),
    nproc: int = typer.Option(
        1, "--nproc", min=1, help="processes of DistributedDataParallel training (torchrun; gloo or nccl)"
    ),
    multirun: bool = typer.Option(
        False, "-m", "--multirun", help="a Hydra sweep: one training per point, e.g. -m model.hidden=64,128"
    ),
) -> None:
    """Train a CNMP; writes runs/<task>/<stamp>/ with config, metrics and checkpoints."""
    from cnmp_cli.config import compose_config
    from cnmp_cli.train import TrainingInterrupted
    from cnmp_cli.train import train as train_model

    overrides = overrides or []
    if multirun:
        import subprocess

        from cnmp_cli.sweep import check_sweep

        console.print(f"sweep of {check_sweep(overrides, config_dir)} trainings")
        command = [sys.executable, "-m", "cnmp_cli.sweep", "-m"]
        command += ["--config-path", str(config_dir.resolve())] if config_dir else []
        raise typer.Exit(subprocess.run(command + overrides).returncode)
    if nproc > 1:
        import subprocess

        checked, _ = compose_config(overrides, config_dir)  # a bad key fails here, once, not in every process
        if checked.trainer.batch_size % nproc:
            raise CnmpError(
                f"trainer.batch_size={checked.trainer.batch_size}: not divisible by --nproc {nproc}, "
                "expected a multiple of it"
            )
        from cnmp_cli.data.format import load_demos

        load_demos(checked.task.dataset)  # a missing or broken file: one error here, not one per rank
        command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"]
        command += ["-m", "cnmp_cli.ddp"] + (["--config-dir", str(config_dir)] if config_dir else [])
        raise typer.Exit(subprocess.run(command + overrides).returncode)
    cfg, raw = compose_config(overrides, config_dir)
    with _progress() as progress:
        bar = progress.add_task(f"train {cfg.task.name}", total=cfg.trainer.steps, info="")

        def on_progress(step: int, steps: int, loss: float, val: float) -> None:
            progress.update(bar, completed=step, total=steps, info=f"loss {loss:.3f}  val_mae {val:.4f}")

        try:
            result = train_model(cfg, raw, overrides, on_progress)
        except TrainingInterrupted as exc:
            err_console.print(str(exc))
            raise typer.Exit(130) from None
    console.print(
        f"best val_mae [bold]{result.best_val_mae:.4f}[/bold] at step {result.best_step}, "
        f"{result.wall_s:.1f} s; run: [bold]{result.run_dir}[/bold]"
    )


@app.command()
def predict(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    cond: list[str] = typer.Option([], "--cond", help="a condition, e.g. t=0.2,x=0.2,y=-0.37; repeatable"),
    cond_file: Path | None = typer.Option(None, "--cond-file", help="CSV of conditions: t,<channel>..."),
    params: str | None = typer.Option(None, "--params", help="task parameters, e.g. h_o=3,h_w=3"),
    demo: str | None = typer.Option(None, "--demo", help="take image/params from this demo (and plot it)"),
    data: Path | None = typer.Option(None, "--data", help="demonstration file (default: the run's dataset)"),
    steps: int = typer.Option(200, "--steps", min=2, help="query points over t in [0, 1]"),
    sigma_lw: float | None = typer.Option(
        None, "--sigma-lw", help="LW aggregation width; 'inf' = plain mean"
    ),
    out: Path | None = typer.Option(None, "--out", help="write the prediction: .h5, .csv or .npz"),
    plot: Path | None = typer.Option(None, "--plot", help="write a PNG like the thesis's Figure 7.2"),
) -> None:
    """Condition a trained CNMP on any subset of channels and predict the whole trajectory."""
    import numpy as np

    from cnmp_cli.data.format import load_demos
    from cnmp_cli.predict import Observation, parse_condition, parse_params, read_conditions
    from cnmp_cli.run import Run
    from cnmp_cli.tasks import get_task

    the_run = Run(run)
    predictor = the_run.best()
    spec = predictor.spec
    conditions = [parse_condition(c, spec.sm_channels) for c in cond]
    if cond_file:
        conditions += read_conditions(cond_file, spec.sm_channels)
    gamma = parse_params(params, spec.param_channels) if params else None
    dataset_path = data or the_run.dataset
    demos = load_demos(dataset_path) if (demo or plot or data) and dataset_path.exists() else None
    truth = None
    if demo:
        if demos is None:
            raise CnmpError(f"--demo {demo}: dataset {dataset_path} is missing, give --data FILE")
        truth = demos.demo(demo)
        gamma = truth.params if gamma is None else gamma
        conditions = conditions or [Observation.start_of(truth, spec.sm_channels)]
    image = truth.obs[spec.image_channel.name][0] if truth is not None and spec.image_channel else None
    prediction = predictor.predict(conditions, steps, gamma, image, sigma_lw)
    table = Table(title=f"prediction of {predictor.run_dir}")
    table.add_column("t")
    for c in spec.sm_channels:
        table.add_column(f"{c.name} mean ± std")
    for i in np.linspace(0, steps - 1, 6).astype(int):
        cells = []
        for c in spec.sm_channels:
            m, s = prediction.channel(c.name)
            cells.append(", ".join(f"{a:.3f}±{b:.3f}" for a, b in zip(m[i], s[i], strict=True)))
        table.add_row(f"{prediction.t[i]:.2f}", *cells)
    console.print(table)
    if out:
        console.print(f"wrote [bold]{prediction.save(out)}[/bold]")
    if plot:
        from cnmp_cli.plot import plot_predictions

        gray = demos.split("train") if demos is not None else []
        task = get_task(spec.task) if spec.task in task_names() else None
        plot_predictions(
            plot,
            [prediction],
            [conditions],
            gray,
            task,
            truth,
            title=f"{spec.task}: " + "; ".join(cond) if cond else spec.task,
        )
        console.print(f"wrote [bold]{plot}[/bold]")


@app.command()
def execute(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    task: str | None = typer.Option(
        None, "--task", help=f"{', '.join(task_names(simulated=True))} (default: the run's task)"
    ),
    cond: list[str] = typer.Option([], "--cond", help="an external goal, as for predict; repeatable"),
    params: str | None = typer.Option(None, "--params", help="task parameters, e.g. h_o=3,h_w=3"),
    perturb: list[str] = typer.Option(
        [],
        "--perturb",
        help="mass:+KG@PHASE | push:[FX,FY,FZ]@PHASE:SECONDS | "
        "obstacle:[DX,DY]@PHASE | joint:[D1,..,D6]@PHASE; repeatable",
    ),
    arg: list[str] = typer.Option([], "--arg", help="scene argument KEY=VALUE, e.g. shape=cube, mass=0.5"),
    seed: int = typer.Option(0, "--seed", help="draws the scene where --arg leaves it open"),
    halt_threshold: list[str] = typer.Option(
        [], "--halt-threshold", help="motor=X, sensor=X or CHANNEL=X (normalized units)"
    ),
    max_halt: float = typer.Option(4.0, "--max-halt", min=0, help="seconds of halt before giving up"),
    condition_on: str = typer.Option("sensors", "--condition-on", help="sensors | all: what is measured now"),
    out: Path | None = typer.Option(None, "--out", help="write the rollout (HDF5)"),
    plot: Path | None = typer.Option(
        None, "--plot", help="predicted vs executed, perturbations marked (PNG)"
    ),
    render: Path | None = typer.Option(None, "--render", help="a GIF of the run"),
) -> None:
    """Close the control loop with a trained CNMP on the simulated UR10, with perturbations."""
    from cnmp_cli.execute import LoopPolicy, parse_perturbation
    from cnmp_cli.execute import execute as run_execution
    from cnmp_cli.predict import Predictor, parse_condition, parse_params

    perturbations = [parse_perturbation(spec) for spec in perturb]
    predictor = Predictor.load(run)
    spec = predictor.spec
    goals = [parse_condition(c, spec.sm_channels) for c in cond]
    gamma = parse_params(params, spec.param_channels) if params else None
    halt = LoopPolicy.with_thresholds(halt_threshold, max_halt_s=max_halt)
    try:
        rollout = run_execution(
            run,
            task,
            goals,
            gamma,
            perturbations,
            seed,
            _task_args(arg),
            halt,
            render,
            predictor,
            condition_on,
        )
    except CnmpError as exc:
        if out and getattr(exc, "rollout", None) is not None:
            exc.rollout.save(out)
        raise
    o = rollout.outcome
    table = Table(title=f"execute {rollout.task} with {predictor.run_dir}")
    table.add_column("measure")
    table.add_column("value")
    rows = [
        ("success", str(o["success"])),
        ("final placement error", f"{o['placement_error_m'] * 100:.1f} cm"),
        ("tracking error (motor dims, normalized)", f"{o['tracking_error']:.3f}"),
        ("total halt time", f"{o['halt_time_s']:.2f} s"),
        ("control rate", f"{o['control_rate_hz']:.0f} ticks/s"),
        ("ticks", str(o["ticks"])),
        ("perturbations", ", ".join(map(str, perturbations)) or "none"),
    ]
    rows += [(k, str(v)) for k, v in o.items() if k in ("shape", "mass", "touched", "failure") and v != ""]
    for row in rows:
        table.add_row(*row)
    console.print(table)
    if out:
        console.print(f"wrote [bold]{rollout.save(out)}[/bold]")
    if plot:
        from cnmp_cli.plot import plot_rollout

        console.print(f"wrote [bold]{plot_rollout(plot, rollout)}[/bold]")
    if render:
        console.print(f"wrote [bold]{render}[/bold]")


@app.command("lever-up")
def lever_up(
    data: Path = typer.Argument(Path("datasets/lever-up.h5"), help="a file made by cnmp record lever-up"),
    out: Path = typer.Option(Path("reports/lever-up"), "--out", help="folder for report.md and the PNGs"),
    quick: bool = typer.Option(False, "--quick", help="3 points of the learning curve instead of 5"),
    seed: int = typer.Option(0, "--seed", help="splits and learner initialization"),
) -> None:
    """Thesis ch. 3: predict the lever-up support corners with ForcePose vs shape-context features."""
    from cnmp_cli.leverup import write_report

    console.print(f"wrote [bold]{write_report(data, out, quick, seed)}[/bold]")


@app.command()
def export(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    out: Path = typer.Option(
        ..., "--out", help="the file to write: .pt2 (torch.export) or .onnx; a .json beside it"
    ),
) -> None:
    """Export a trained model to torch.export or ONNX (network units; the .json holds the normalization)."""
    from cnmp_cli.model.export import export_program
    from cnmp_cli.run import Run

    predictor = Run(run).best()
    path = export_program(predictor.model, predictor.spec, out)
    console.print(f"wrote [bold]{path}[/bold] and {out.with_suffix('.json')}")


@app.command()
def bench(
    suite: str = typer.Argument("all", help="inference | training | sim | cli | all"),
    repeats: int = typer.Option(7, "--repeats", min=1, help="timed repeats per figure (median, min-max)"),
    quick: bool = typer.Option(False, "--quick", help="tiny sizes: a smoke run, not figures to quote"),
    out: Path = typer.Option(Path("benchmarks/results"), "--out", help="folder for bench.json and the PNGs"),
    threads: int = typer.Option(1, "--threads", min=1, help="torch / BLAS / OpenMP threads"),
) -> None:
    """Benchmarks, each timed next to its baseline in the same run: a table, JSON and plots."""
    import os
    import subprocess

    from cnmp_cli.bench import SUITES, run

    suites = list(SUITES) if suite == "all" else [suite]
    if suite != "all" and suite not in SUITES:
        raise CnmpError(f"bench {suite}: unknown suite, expected one of {', '.join(SUITES)} or all")
    if os.environ.get("CNMP_BENCH_THREADS") != str(threads):  # thread pools are fixed at import: re-exec
        env = {**os.environ, "CNMP_BENCH_THREADS": str(threads)}
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(threads)
        raise typer.Exit(
            subprocess.run([sys.executable, "-m", "cnmp_cli.cli", *sys.argv[1:]], env=env).returncode
        )
    import torch

    torch.set_num_threads(threads)
    run(suites, repeats, quick, out, console)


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
    seed: int = typer.Option(0, "--seed", help="recordings, trainings and test draws"),
    run: Path | None = typer.Option(
        None, "--run", help="evaluate this run folder instead of training (one experiment)"
    ),
) -> None:
    """The thesis's experiments against ProMP, DMP and GMR: data, training, evaluation, one report each."""
    from cnmp_cli.experiments import reproduce as reproduce_all

    path = reproduce_all(list(experiments or ["all"]), out, quick, seed, log=console.print, run=run)
    console.print(f"wrote [bold]{path}[/bold]")


def main() -> None:
    """Entry point: user errors print one line and exit 2; everything else is a bug with a traceback."""
    try:
        app()
    except CnmpError as exc:
        err_console.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
