"""The ``cnmp`` command line: one thin function per subcommand over the library of the same names."""

from __future__ import annotations

import errno
import os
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
MAX_STEPS = 1_000_000  # query points of one prediction
PREDICT_STEPS = 200  # cnmp predict's default query points (--split predicts at each demo's own phases)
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


def _warn_outside_training(spec, gamma) -> None:
    """One warning line when --params lie outside what the model was trained on (it extrapolates)."""
    outside = spec.outside_training(gamma) if gamma is not None else []
    if outside:
        err_console.print(
            f"warning: --params {', '.join(outside)}: outside the training range, the model extrapolates",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )


def _task_args(items: list[str]) -> dict:
    import yaml

    args = {}
    for item in items:
        if "=" not in item:
            raise CnmpError(f"--arg {item}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        if key in args:
            raise CnmpError(f"--arg {item}: {key} is given twice")
        try:
            args[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise CnmpError(f"--arg {item}: not a value ({str(exc).splitlines()[0]})") from None
    return args


@app.command()
def record(
    task: str = typer.Argument(..., help=", ".join(task_names() + [LEVER_UP])),
    n_demos: int | None = typer.Option(
        None, "--n-demos", min=0, help="training demos (task default if unset; 0 only with --n-test)"
    ),
    n_valid: int | None = typer.Option(None, "--n-valid", min=0, help="validation demos (task default)"),
    n_test: int = typer.Option(
        0, "--n-test", help="test demos under /mask/test, never trained or validated on (default 0)"
    ),
    steps: int | None = typer.Option(None, "--steps", min=2, help="samples per demo (task default)"),
    seed: int = typer.Option(0, "--seed"),
    out: Path | None = typer.Option(None, "--out", help="HDF5 file (default datasets/<task>.h5)"),
    arg: list[str] = typer.Option([], "--arg", help="generator argument KEY=VALUE, repeatable"),
    commit_every: float = typer.Option(1.0, "--commit-every", min=0, help="seconds between commits to disk"),
    render: Path | None = typer.Option(None, "--render", help="write a GIF of the first demo (ur10-* tasks)"),
    n_shapes: int = typer.Option(100, "--n-shapes", min=1, help="lever-up only: random shapes to simulate"),
    force: bool = typer.Option(False, "--force", help="replace an --out file that is not a demo file"),
    workers: str = typer.Option(
        "1", "--workers", help="worker processes making demos (N >= 1, or 'auto' for the cores)"
    ),
    backend: str = typer.Option("loky", "--backend", help="where workers run: loky (local) or ray"),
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
                force,
                workers,
                backend,
                n_test,
            )
        except KeyboardInterrupt:
            err_console.print(
                f"interrupted; {out} holds the complete demos; run the same command to resume",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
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
        if c.role == "param":  # this channel's slice of gamma
            start = sum(p.dim for p in demos.by_role("param")[: demos.by_role("param").index(c)])
            values = np.stack([d.params[start : start + c.dim] for d in demos.demos])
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
    from cnmp_cli.config import compose_config, user_config_dir
    from cnmp_cli.train import TrainingInterrupted
    from cnmp_cli.train import train as train_model

    overrides = overrides or []
    if multirun:
        import subprocess

        from cnmp_cli.sweep import DATA, check_sweep, sweep_app_arguments

        console.print(f"sweep of {check_sweep(overrides, config_dir)} trainings")
        user = user_config_dir(config_dir)  # each job composes as cnmp train does (sweep.main)
        command = [sys.executable, "-m", "cnmp_cli.sweep", "-m", *sweep_app_arguments(user, overrides)]
        overrides = [DATA + o.removeprefix("data=") if o.startswith("data=") else o for o in overrides]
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
            result = train_model(cfg, raw, overrides, on_progress, log=console.print)
        except TrainingInterrupted as exc:
            err_console.print(str(exc), markup=False, highlight=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None
    console.print(
        f"best val_mae [bold]{result.best_val_mae:.4f}[/bold] at step {result.best_step}, "
        f"{result.wall_s:.1f} s; run: [bold]{result.run_dir}[/bold]"
    )


@app.command()
def predict(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    member: list[Path] = typer.Option(
        [], "--member", help="another run on the same data: predict as their ensemble; repeatable"
    ),
    cond: list[str] = typer.Option([], "--cond", help="a condition, e.g. t=0.2,x=0.2,y=-0.37; repeatable"),
    cond_file: Path | None = typer.Option(None, "--cond-file", help="CSV of conditions: t,<channel>..."),
    params: str | None = typer.Option(None, "--params", help="task parameters, e.g. h_o=3,h_w=3"),
    demo: str | None = typer.Option(None, "--demo", help="take image/params from this demo (and plot it)"),
    data: Path | None = typer.Option(None, "--data", help="demonstration file (default: the run's dataset)"),
    steps: int = typer.Option(
        PREDICT_STEPS, "--steps", min=2, max=MAX_STEPS, help="query points over t in [0, 1]"
    ),
    sigma_lw: float | None = typer.Option(
        None, "--sigma-lw", help="LW aggregation width (> 0); 'inf' = plain mean"
    ),
    out: Path | None = typer.Option(None, "--out", help="write the prediction: .h5, .csv or .npz"),
    plot: Path | None = typer.Option(None, "--plot", help="write a PNG like the thesis's Figure 7.2"),
    force: bool = typer.Option(False, "--force", help="replace an --out file of another kind"),
    split: str | None = typer.Option(
        None, "--split", help="predict every demo of this split (e.g. test) and report its error; --out: CSV"
    ),
    condition_at: str | None = typer.Option(
        None,
        "--condition-at",
        help="with --split: fractions of each demo to condition on, e.g. 0,1 "
        "(default: the run's trainer.val_condition_at)",
    ),
) -> None:
    """Condition a trained CNMP on any subset of channels and predict the whole trajectory."""
    from cnmp_cli.outputs import PREDICTION, check_output, claim

    if split is not None:
        given = {"--cond": cond, "--cond-file": cond_file, "--params": params, "--demo": demo, "--plot": plot}
        given |= {
            "--sigma-lw": sigma_lw is not None,
            "--steps": steps != PREDICT_STEPS,
        }  # each demo at its own phases
        clash = [name for name, value in given.items() if value]
        if clash:
            raise CnmpError(f"--split {split}: conditions each demo itself, expected no {', '.join(clash)}")
        _predict_split(run, member, data, split, condition_at, out, force)
        return
    if condition_at is not None:
        raise CnmpError("--condition-at: only with --split (a split's demos to condition)")
    if out:
        check_output(out, (".h5", ".hdf5", ".csv", ".npz"), "--out")
        claim(out, PREDICTION, force)
    if plot:
        check_output(plot, (".png",), "--plot")
    if sigma_lw is not None and not sigma_lw > 0:
        raise CnmpError(f"--sigma-lw {sigma_lw:g}: expected a width > 0 (inf: the plain mean)")
    import numpy as np

    from cnmp_cli.data.format import load_demos
    from cnmp_cli.predict import (
        Observation,
        check_demos_fit,
        load_predictor,
        parse_condition,
        parse_params,
        read_conditions,
    )
    from cnmp_cli.run import Run
    from cnmp_cli.tasks import get_task

    the_run = Run(run)
    predictor = load_predictor(the_run.path, member)
    spec = predictor.spec
    conditions = [parse_condition(c, spec.sm_channels) for c in cond]
    if cond_file:
        conditions += read_conditions(cond_file, spec.sm_channels)
    gamma = parse_params(params, spec.param_channels) if params else None
    _warn_outside_training(spec, gamma)
    dataset_path = data or the_run.dataset
    demos = load_demos(dataset_path) if (demo or plot or data) and dataset_path.exists() else None
    if demos is not None:
        check_demos_fit(demos, spec)
    truth = None
    if demo:
        if demos is None:
            raise CnmpError(f"--demo {demo}: dataset {dataset_path} is missing, give --data FILE")
        truth = demos.demo(demo)
        gamma = truth.params if gamma is None else gamma
        conditions = conditions or [Observation.start_of(truth, spec.sm_channels)]
    image = truth.obs[spec.image_channel.name][0] if truth is not None and spec.image_channel else None
    prediction = predictor.predict(conditions, steps, gamma, image, sigma_lw)
    written = [prediction.save(out, force)] if out else []  # the files first: a closed pipe loses none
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
        written.append(plot)
    table = Table(title=f"prediction of {predictor.run_dir}")
    table.add_column("t")
    for c in spec.sm_channels:
        table.add_column(f"{c.name} mean ± std")
    for i in np.unique(np.linspace(0, steps - 1, 6).round().astype(int)):  # 6 rows, fewer for fewer steps
        cells = []
        for c in spec.sm_channels:
            m, s = prediction.channel(c.name)
            cells.append(", ".join(f"{a:.3f}±{b:.3f}" for a, b in zip(m[i], s[i], strict=True)))
        table.add_row(f"{prediction.t[i]:.2f}", *cells)
    console.print(table)
    for path in written:
        console.print(f"wrote [bold]{path}[/bold]")


def _predict_split(
    run: Path,
    member: list[Path],
    data: Path | None,
    split: str,
    condition_at: str | None,
    out: Path | None,
    force: bool,
) -> None:
    """``cnmp predict RUN --split NAME``: every demo of that split, its error per channel, and their mean."""
    import csv

    import numpy as np

    from cnmp_cli.data.format import load_demos
    from cnmp_cli.outputs import ERRORS, check_output, claim
    from cnmp_cli.predict import check_demos_fit, held_out_errors, load_predictor
    from cnmp_cli.run import Run

    if out:
        check_output(out, (".csv",), "--out")
        claim(out, ERRORS, force)
    the_run = Run(run)
    if condition_at is None:
        fractions = list(the_run.config.get("trainer", {}).get("val_condition_at", [0.0]))
    else:
        try:
            fractions = [float(f) for f in condition_at.split(",")]
        except ValueError:
            fractions = []
        if not fractions or not all(0.0 <= f <= 1.0 for f in fractions):
            raise CnmpError(f"--condition-at {condition_at}: expected fractions in [0, 1], e.g. 0,1")
    dataset_path = data or the_run.dataset
    if not dataset_path.exists():
        raise CnmpError(f"--split {split}: dataset {dataset_path} is missing, give --data FILE")
    demos = load_demos(dataset_path)
    if split not in demos.masks:
        have = ", ".join(sorted(demos.masks)) or "none"
        raise CnmpError(f"--split {split}: {dataset_path} has no such split, expected one of: {have}")
    chosen = demos.split(split)
    if not chosen:
        raise CnmpError(f"--split {split}: {dataset_path} has no demo in that split")
    predictor = load_predictor(the_run.path, member)
    check_demos_fit(demos, predictor.spec)
    errors = held_out_errors(predictor, chosen, fractions)
    names = [c.name for c in predictor.channels]
    console.print(
        f"{split} demos of {dataset_path}, conditioned at {', '.join(f'{f:g}' for f in fractions)} of "
        "each: mean absolute error (user units)",
        soft_wrap=True,
    )
    table = Table()
    for column in ["demo", *names, "all SM dims"]:
        table.add_column(column)
    for e in errors:
        table.add_row(e.demo, *(f"{e.per_channel[n]:.4g}" for n in names), f"{e.overall:.4g}")
    mean = {n: float(np.mean([e.per_channel[n] for e in errors])) for n in names}
    overall = float(np.mean([e.overall for e in errors]))
    table.add_row(f"mean of {len(errors)}", *(f"{mean[n]:.4g}" for n in names), f"{overall:.4g}")
    console.print(table)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["demo", *(f"{n}_mae" for n in names), "all_mae"])
            for e in errors:
                writer.writerow([e.demo, *(e.per_channel[n] for n in names), e.overall])
        console.print(f"wrote [bold]{out}[/bold]")


@app.command()
def execute(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    member: list[Path] = typer.Option(
        [], "--member", help="another run on the same data: predict as their ensemble; repeatable"
    ),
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
    timeout: float = typer.Option(600.0, "--timeout", help="wall-clock seconds one run may take (> 0)"),
    force: bool = typer.Option(False, "--force", help="replace an --out file of another kind"),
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
    from cnmp_cli.predict import load_predictor, parse_condition, parse_params

    perturbations = [parse_perturbation(spec) for spec in perturb]
    predictor = load_predictor(run, member)
    spec = predictor.spec
    goals = [parse_condition(c, spec.sm_channels) for c in cond]
    gamma = parse_params(params, spec.param_channels) if params else None
    _warn_outside_training(spec, gamma)
    from cnmp_cli.outputs import ROLLOUT, check_output, claim

    if out:
        check_output(out, (".h5", ".hdf5"), "--out")
        claim(out, ROLLOUT, force)
    if plot:
        check_output(plot, (".png",), "--plot")
    if render:
        check_output(render, (".gif",), "--render")
    halt = LoopPolicy.with_thresholds(halt_threshold, max_halt_s=max_halt, timeout_s=timeout)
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
            exc.rollout.save(out, force)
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
        console.print(f"wrote [bold]{rollout.save(out, force)}[/bold]")
    if plot:
        from cnmp_cli.plot import plot_rollout

        console.print(f"wrote [bold]{plot_rollout(plot, rollout)}[/bold]")
    if render:
        console.print(f"wrote [bold]{render}[/bold]")
    if not o["success"]:
        raise typer.Exit(EXIT_NOT_ACHIEVED)  # the outcome is printed and the rollout saved


@app.command("import")
def import_data(
    kind: str = typer.Argument(..., help="lerobot | rosbag | csv | robomimic"),
    source: Path = typer.Argument(
        ..., help="a LeRobot v3 folder, a ROS 2 bag folder / ROS 1 .bag, a folder of CSVs"
    ),
    out: Path = typer.Option(..., "--out", help="the demonstration file to write, e.g. datasets/NAME.h5"),
    mapping: list[str] = typer.Option(
        [], "--map", help="TOPIC_OR_COLUMN=CHANNEL[:ROLE] (motor, sensor, param, image); repeatable"
    ),
    params: list[str] = typer.Option([], "--params", help="a column or episode key whose value is gamma"),
    rate: float = typer.Option(30.0, "--rate", help="rosbag: the common clock (Hz) streams are resampled to"),
    split_gap: float | None = typer.Option(None, "--split-gap", help="rosbag: a gap (s) that starts a demo"),
    image_size: int = typer.Option(32, "--image-size", min=8, help="side of image channels (pixels)"),
    valid_fraction: float = typer.Option(0.2, "--valid-fraction", min=0, max=0.9, help="demos masked valid"),
    test_fraction: float = typer.Option(
        0.0, "--test-fraction", help="demos masked test: never trained or validated on (default 0)"
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="the valid and test splits"),
) -> None:
    """Import your own demonstrations (LeRobot, ROS bags / MCAP, CSV, robomimic) into a demo file."""
    from cnmp_cli.data.importers import import_demos, parse_mapping
    from cnmp_cli.outputs import check_output

    check_output(out, (".h5", ".hdf5"), "--out")  # the demo file is HDF5, whatever the source was
    report = import_demos(
        kind,
        source,
        out,
        mapping=parse_mapping(mapping) if mapping else None,
        params=params or None,
        rate_hz=rate,
        split_gap_s=split_gap,
        image_size=image_size,
        valid_fraction=valid_fraction,
        seed=seed,
        test_fraction=test_fraction,
    )
    table = Table(title=f"{source} -> {report.path}")
    for col in ("source", "channel", "role", "dim"):
        table.add_column(col)
    for name, channel, role, dim in report.rows:
        table.add_row(name, channel, role, str(dim))
    console.print(table)
    for line in report.skipped:
        console.print(f"skipped: {line}")
    for line in report.notes:
        err_console.print(f"note: {line}", markup=False, highlight=False, soft_wrap=True)
    console.print(
        f"wrote [bold]{report.path}[/bold]: {report.num_demos} demos ({report.num_valid} valid, "
        f"{report.num_test} test)"
    )
    inspect(report.path)


@app.command("export-data")
def export_data(
    file: Path = typer.Argument(..., help="a demonstration file"),
    to: str = typer.Option("lerobot", "--to", help="lerobot"),
    out: Path = typer.Argument(..., help="the folder to write"),
    fps: float | None = typer.Option(None, "--fps", help="frames per second (default: the demos' rate)"),
) -> None:
    """Write a demonstration file in another ecosystem's format (a LeRobot v3 dataset folder)."""
    from cnmp_cli.data.exporters import export_demos

    console.print(f"wrote [bold]{export_demos(to, file, out, fps=fps)}[/bold]")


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
    force: bool = typer.Option(False, "--force", help="replace a .json beside it of another kind"),
) -> None:
    """Export a trained model to torch.export or ONNX (network units; the .json holds the normalization)."""
    from cnmp_cli.model.export import check_export_path, export_program
    from cnmp_cli.outputs import EXPORT, claim
    from cnmp_cli.predict import Predictor

    check_export_path(out)
    claim(out.with_suffix(".json"), EXPORT, force)
    predictor = Predictor.load(run)
    claim(out.with_suffix(".json"), EXPORT, force, remove=True)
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
) -> None:
    """The thesis's experiments against ProMP, DMP and GMR: data, training, evaluation, one report each."""
    from cnmp_cli.experiments import reproduce as reproduce_all
    from cnmp_cli.experiments import resolve_seeds, rewrite_summary
    from cnmp_cli.outputs import REPORTS, claim

    if summary:
        if experiments:
            raise CnmpError(f"--summary: rewrites the whole table of {out}, expected no experiment names")
        path = rewrite_summary(out)
        console.print(path.read_text(), markup=False, highlight=False, soft_wrap=True)
        return
    from cnmp_cli.parallel import check_backend, check_launcher, resolve_workers

    if seed < 0:
        raise CnmpError(f"--seed {seed}: expected a seed >= 0")
    seeds = resolve_seeds(seeds, quick, run)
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
    )
    console.print(f"wrote [bold]{path}[/bold]")


EXIT_OK, EXIT_NOT_ACHIEVED, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_CLOSED_PIPE = 0, 1, 2, 70, 141
# OS errors on a path the user gave: no permission, a read-only place, a folder where a file goes, no room
USER_OS_ERRORS = {
    errno.EACCES, errno.EPERM, errno.EROFS, errno.EISDIR, errno.ENOTDIR, errno.ENOSPC, errno.EDQUOT,
    errno.ENAMETOOLONG,
}


def main() -> None:
    """Entry point. Exit codes: 0 success, 1 task not achieved (execute), 2 bad input (one line naming it),
    130 / 143 interrupted by SIGINT / SIGTERM, 70 an internal error (one line pointing to a log file that
    holds the traceback), 75 a worker process died (what was complete is kept; rerun to resume), 141 the
    reader of its output went away (``| head``), as for a program that SIGPIPE stopped."""
    import signal

    from typer._click.exceptions import NoArgsIsHelpError, UsageError  # typer's own copy of click's
    from typer._click.utils import PacifyFlushWrapper

    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        code = app(standalone_mode=False) or 0
    except SystemExit as stop:  # rich and typer exit 1 on a closed pipe (stdout wrapped or sent to
        # /dev/null first), and nothing else here raises SystemExit(1): tell it from "not achieved"
        closed_pipe = stop.code == 1 and (isinstance(sys.stdout, PacifyFlushWrapper) or _stdout_is_devnull())
        sys.exit(EXIT_CLOSED_PIPE if closed_pipe else stop.code)
    except NoArgsIsHelpError as exc:
        err_console.print(exc.format_message(), markup=False, highlight=False)
        sys.exit(EXIT_BAD_INPUT)
    except UsageError as exc:  # a bad option or argument: one line, as for every bad input
        err_console.print(f"error: {exc.format_message()}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(EXIT_BAD_INPUT)
    except typer.Abort:
        err_console.print("interrupted", markup=False, highlight=False)
        sys.exit(130)
    except CnmpError as exc:  # one line, even where a library's message it quotes has several
        message = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        err_console.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        err_console.print("interrupted", markup=False, highlight=False)
        sys.exit(130)
    except Terminated:
        err_console.print("terminated", markup=False, highlight=False)
        sys.exit(143)
    except BrokenPipeError:  # `cnmp ... | head -1`: the reader left; what the command writes is written
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        sys.exit(EXIT_CLOSED_PIPE)
    except OSError as exc:
        if exc.errno not in USER_OS_ERRORS or not exc.filename:
            _internal_error(exc)
        # a folder or file the user named cannot be used as asked: theirs to fix, not a bug
        err_console.print(f"error: {exc.filename}: {exc.strerror}", markup=False, highlight=False)
        sys.exit(EXIT_BAD_INPUT)
    except Exception as exc:  # a bug: the traceback goes to a file, one line to the user
        _internal_error(exc)
    sys.exit(code)


def _stdout_is_devnull() -> bool:
    try:
        out, null = os.fstat(sys.__stdout__.fileno()), os.stat(os.devnull)
    except (OSError, ValueError, AttributeError):
        return False
    return (out.st_dev, out.st_ino) == (null.st_dev, null.st_ino)


def _internal_error(exc: BaseException) -> None:
    log = _write_traceback()
    err_console.print(
        f"internal error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''} "
        f"(traceback in {log}; please report it)",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    sys.exit(EXIT_INTERNAL)


class Terminated(Exception):
    """SIGTERM, raised where the process is (training turns it into a stop at a step boundary)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def _write_traceback() -> Path:
    """The current exception's traceback, in a log file under the system's temporary folder."""
    import tempfile
    import time
    import traceback

    path = Path(tempfile.gettempdir()) / f"cnmp-error-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    path.write_text(f"cnmp {' '.join(sys.argv[1:])}\n\n{traceback.format_exc()}")
    return path


if __name__ == "__main__":
    main()
