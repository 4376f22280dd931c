"""``cnmp reproduce``: the thesis's experiments (§7.1-§7.6 and chapter 3), each against its baselines, one
file each.

Every experiment records its data under ``OUT/<experiment>/data``, then, for each training seed, trains,
evaluates and writes ``OUT/<experiment>/seed-<s>/report.md`` with its PNG figures and ``results.json``;
``OUT/<experiment>/report.md`` gives each figure across the seeds with its interval, and ``OUT/README.md``
the table across experiments (this tool's number, the thesis's, the baselines'). ``quick`` runs each with
small settings (a few minutes in all); the default settings are the thesis's (and the task configs'), and
each report states its run time. ``run`` evaluates an existing run folder instead of training the
experiment's model.
"""

from __future__ import annotations

import json
import time
from functools import partial
from pathlib import Path

from cnmp_cli.errors import CnmpError
from cnmp_cli.experiments import (  # noqa: F401  (each module registers its experiment, in this order)
    containers,
    lever_up,
    obstacle2d,
    pick_place,
    rooms,
    tanh_blend,
    visual,
)
from cnmp_cli.experiments.report import EXPERIMENTS, Context, rewrite_across_seeds, write_across_seeds
from cnmp_cli.experiments.stats import INTERVALS
from cnmp_cli.experiments.variants import (
    NotADeparture,
    cell,
    reports_folder,
    resolve_variant,
    write_ablations,
)
from cnmp_cli.parallel import check_backend, check_launcher, ordered, resolve_workers

ORDER = ["obstacle2d", "rooms", "ur10-visual", "ur10-pick-place", "ur10-containers", "tanh-blend", "lever-up"]
EXPERIMENTS.update({name: EXPERIMENTS.pop(name) for name in ORDER})  # the thesis's order


def reproduce(
    names: list[str],
    out: str | Path = "reports",
    quick: bool = False,
    seed: int = 0,
    log=print,
    run: str | Path | None = None,
    jobs: int | str = 1,
    backend: str = "loky",
    launcher: str = "local",
    seeds: int | None = None,
    variant: str | None = None,
) -> Path:
    """Run the experiments ``names`` (``["all"]``: every one) and write their reports and the summary;
    ``seeds`` models per experiment, trained from the seeds ``seed`` .. ``seed + seeds - 1`` on the same
    recordings and evaluated on the same test episodes (default 3; 1 with ``quick`` or ``run``);
    ``run``: evaluate that run folder instead of training (one experiment, of the run's task). ``jobs``
    runs the independent units side by side (``backend``: local processes or Ray): the seeds' trainings and
    the experiments (``waves``), and inside one that runs alone its recordings' demos and test episodes;
    ``launcher`` where the trainings run (here, or through submitit). The results are those of a serial
    run whose trainings have the same threads (a unit side by side with others trains on its share of
    the cores, and a convolution's gradient can depend on the thread count). ``variant``: run that variant
    of each experiment's CNMP (``cnmp_cli.experiments.variants``) instead of the default, an experiment
    whose CNMP it does not change skipped."""
    jobs = resolve_workers(jobs, "--jobs")
    check_backend(backend)
    check_launcher(launcher)
    names = list(EXPERIMENTS) if names in (["all"], []) else names
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise CnmpError(f"unknown experiment {unknown[0]!r}, expected all or one of {', '.join(EXPERIMENTS)}")
    if run is not None and len(names) != 1:
        raise CnmpError(f"--run {run}: evaluates one experiment's model, expected one experiment name")
    seeds = resolve_seeds(seeds, quick, run)
    if variant not in (None, "default") and run is not None:
        raise CnmpError(
            f"--variant {variant} --run {run}: a variant trains its own CNMP, expected one of them"
        )
    variant = resolve_variant(variant)
    out = Path(out)
    summary_path = out / "summary.json"
    done = read_summary(out)  # the experiments reproduced into ``out`` before
    train_seeds = list(range(seed, seed + seeds))
    settings = {"out": out, "quick": quick, "seed": seed, "run": run, "launcher": launcher, "seeds": seeds}
    settings["variant"] = variant
    times: dict[str, dict[int, float | None]] = {name: {} for name in names}
    for wave in waves(names, train_seeds, jobs):
        side = min(jobs, len(wave))  # units side by side; each gets its share of the jobs
        # units side by side run as jobs of ``backend``, each unit's own jobs (its share) in its process
        inner = {"jobs": max(1, jobs // side), "backend": backend if side == 1 else "loky"}
        unit = partial(run_seed, **settings, **inner, log=log if side == 1 else None)
        unit_backend = backend if side > 1 else "loky"  # one at a time: in this process
        for (name, train_seed), seconds in zip(wave, ordered(unit, wave, side, unit_backend), strict=True):
            times[name][train_seed] = seconds
            if len(times[name]) < seeds:
                continue
            exp = EXPERIMENTS[name]
            if None in times[name].values():  # the variant is not one of its departures
                if exp.trains_cnmp:
                    merge_variant(done, name, exp.section, variant.name, {}, log)
            else:
                total = sum(times[name].values())  # the seeds' own times, whether side by side or not
                folder = reports_folder(out / name, variant and variant.name)
                rows = write_across_seeds(folder, exp.title, quick, seed, train_seeds, total)
                figures = {"rows": rows, "seconds": total, "quick": quick, "seed": seed, "seeds": seeds}
                figures["trainings"] = trainings(folder)
                if variant is None:  # a new default: the variants run beside the old one are not beside it
                    done[name] = {"section": exp.section, **figures, "side_by_side": side}
                    (out / name / "ablations.md").unlink(missing_ok=True)
                else:
                    merge_variant(done, name, exp.section, variant.name, figures, log)
                log(f"  wrote {folder / 'report.md'} ({total:.0f} s)")
            summary_path.write_text(json.dumps(done, indent=1))  # after each: an interruption keeps them
            write_summary(done, out)
            if "rows" in done.get(name, {}) and done[name].get("variants"):
                write_ablations(out / name, done[name]["rows"], done[name]["variants"])
    return out / "README.md"


def merge_variant(done: dict, name: str, section: str, variant: str, figures: dict, log) -> None:
    """Put a variant run's ``figures`` (a summary entry; {}: not one of the experiment's departures) under
    ``done[name]["variants"]``, unless the experiment's default ran with other settings (quick, recording
    seed, seeds), beside which it would not stand."""
    default = done.get(name, {})
    differ = [k for k in ("quick", "seed", "seeds") if figures and k in default and default[k] != figures[k]]
    if differ:
        log(f"  {name} --variant {variant}: not put beside the default, which ran with another {differ[0]}")
        return
    done.setdefault(name, {"section": section}).setdefault("variants", {})[variant] = figures


def waves(names: list[str], train_seeds: list[int], jobs: int) -> list[list[tuple[str, int]]]:
    """The (experiment, training seed) units of a study, in waves whose units may run side by side:
    serially, one wave, experiment by experiment; with ``jobs`` > 1, first every experiment's first seed
    (which records its data), then the other seeds of all of them (which reuse it)."""
    if jobs == 1:
        return [[(name, s) for name in names for s in train_seeds]]
    first, rest = train_seeds[0], train_seeds[1:]
    return [[(name, first) for name in names]] + (
        [[(name, s) for s in rest for name in names]] if rest else []
    )


def run_seed(
    unit: tuple[str, int],
    out: Path,
    quick: bool,
    seed: int,
    run,
    backend: str,
    launcher: str,
    seeds: int,
    jobs: int,
    log,
    variant=None,
) -> float | None:
    """Run experiment ``unit[0]`` for the training seed ``unit[1]`` (its CNMP's ``variant``) and write its
    seed's report; its run time in seconds, None where the variant is not one of its departures. ``log``
    None (a unit side by side with others): its lines go to stdout, each named after the unit."""
    name, train_seed = unit
    exp = EXPERIMENTS[name]
    if log is None:
        log = partial(_print_named, f"{name} seed {train_seed}:")
    elif train_seed == seed:
        log(f"{exp.section} {name}: {exp.title}")
    if seeds > 1:
        log(f"  training seed {train_seed}")
    t0 = time.perf_counter()
    ctx = Context(name, exp.title, out, quick, seed, log, Path(run) if run else None, exp.primary)
    ctx.jobs, ctx.backend, ctx.launcher, ctx.train_seed = jobs, backend, launcher, train_seed
    ctx.variant = variant
    if variant is not None and not exp.trains_cnmp:
        log(f"  skipped: --variant {variant.name}: {name} trains no CNMP")
        return None
    try:
        exp.run(ctx)
    except NotADeparture as exc:
        log(f"  skipped: {exc}")
        return None
    seconds = time.perf_counter() - t0
    if not ctx.own_report:
        ctx.write(seconds)
    return seconds


def _print_named(name: str, line: str) -> None:
    print(name, line.strip(), flush=True)


def resolve_seeds(seeds: int | None, quick: bool, run) -> int:
    """The number of training seeds: ``seeds``, by default 3 (1 with ``quick`` or a given ``run``)."""
    seeds = (1 if quick or run is not None else 3) if seeds is None else seeds
    if seeds < 1:
        raise CnmpError(f"--seeds {seeds}: expected a number of training seeds >= 1")
    if run is not None and seeds != 1:
        raise CnmpError(f"--run {run} --seeds {seeds}: a given run is one model, expected --seeds 1")
    return seeds


def read_summary(out: str | Path) -> dict:
    """``OUT/summary.json``: the rows of every experiment reproduced into ``out`` ({} when none)."""
    path = Path(out) / "summary.json"
    try:
        return json.loads(path.read_text()) if path.exists() else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CnmpError(f"{path}: not a summary written by cnmp reproduce ({exc}); delete it") from exc


def rewrite_summary(out: str | Path) -> Path:
    """``OUT/README.md`` written again from ``OUT/summary.json`` (``cnmp reproduce --summary``), and each
    experiment's report across seeds from its seeds' results.json where its folder is there."""
    out = Path(out)
    done = read_summary(out)
    if not done:
        raise CnmpError(f"{out / 'summary.json'}: no such summary; run cnmp reproduce --out {out} first")
    for name, exp in done.items():
        if (out / name / "results.json").exists() and "seeds" in exp:
            exp["rows"] = rewrite_across_seeds(out / name)
            exp["trainings"] = trainings(out / name)
        for variant, figures in exp.get("variants", {}).items():
            folder = reports_folder(out / name, variant)
            if (folder / "results.json").exists():
                figures["rows"], figures["trainings"] = rewrite_across_seeds(folder), trainings(folder)
        if "rows" in exp and exp.get("variants") and (out / name).is_dir():
            write_ablations(out / name, exp["rows"], exp["variants"])
    (out / "summary.json").write_text(json.dumps(done, indent=1))
    return write_summary(done, out)


def trainings(folder: Path) -> int:
    """How many CNMPs the seeds of the experiment folder ``folder`` trained (every ``training`` entry of
    each seed's results.json but a given run's); 0 where its results are not there."""
    try:
        seeds = json.loads((folder / "results.json").read_text())["seeds"]
        runs = [json.loads((folder / f"seed-{s}" / "results.json").read_text()) for s in seeds]
    except (OSError, KeyError, json.JSONDecodeError):
        return 0
    return sum(not t.get("given") for r in runs for t in r.get("training", {}).values())


def write_summary(experiments: dict, out: Path) -> Path:
    """``OUT/README.md``: one table across every experiment reproduced so far in ``out``."""
    columns = [
        "thesis CNMP",
        "experts",
        "ProMP",
        "contextual ProMP",
        "linear fit",
        "DMP",
        "GMR",
        "plain CNMP",
        "SVM",
    ]
    lines = [
        "# cnmp reproduce: the thesis's experiments",
        "",
        "| experiment | metric | this tool | thesis | " + " | ".join(columns) + " | run time |",
        "| --- | --- | --- | --- | " + " | ".join("---" for _ in columns) + " | --- |",
    ]
    footer = [
        "",
        INTERVALS,
        "Each experiment's report gives every seed's value; its test set is named there.",
        "The run time is the sum of the seeds' own times, every CNMP they trained included (their number "
        "follows: seeds x the models each trains, ensemble members and the models beside the CNMP); with "
        "--jobs, seeds and experiments run side by side, so the study takes less.",
        "The thesis CNMP column: `--variant thesis`, the thesis's network, standardization and loss on the "
        "same data, seeds and training budget (one model; `cnmp_cli/experiments/variants.py`); each "
        "experiment's ablations.md puts every variant run beside its default, with its run time.",
    ]
    order = [n for n in EXPERIMENTS if "rows" in experiments.get(n, {})]  # a default run, not variants alone
    for name in order:
        exp = experiments[name]
        n = exp.get("seeds", 1)
        trained = exp.get("trainings", 0)
        when = (
            f"{exp['seconds']:.0f} s, {n} seed{'s' if n > 1 else ''}"
            + (f", {trained} CNMP training{'s' if trained > 1 else ''}" if trained else "")
            + (" (quick)" if exp["quick"] else "")
        )
        thesis = exp.get("variants", {}).get("thesis", {}).get("rows", [])
        for row in exp["rows"]:
            cells = [row.get(c, "") for c in columns]
            cells[0] = cell(thesis, row["metric"])
            lines.append(
                f"| [{exp['section']} {name}]({name}/report.md) | {row['metric']} | {row['cnmp']} | "
                f"{row['thesis']} | " + " | ".join(cells) + f" | {when} |"
            )
    path = out / "README.md"
    path.write_text("\n".join(lines + footer) + "\n")
    return path
