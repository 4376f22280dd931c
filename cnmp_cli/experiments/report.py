"""What every experiment shares: its folder, data, training and report under construction (``Context``),
and the registry of experiments."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cnmp_cli.config import compose_config
from cnmp_cli.data.format import DemoSet, load_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.experiments.stats import CONFIDENCE, INTERVALS, Part, combine_rows, per_seed_text, to_json
from cnmp_cli.experiments.variants import NotADeparture, Variant, changes, reports_folder, variant_text
from cnmp_cli.parallel import submitted
from cnmp_cli.predict import Ensemble, Predictor
from cnmp_cli.record import record
from cnmp_cli.run import Run
from cnmp_cli.train import train

if TYPE_CHECKING:
    from cnmp_cli.execute import LoopPolicy

TEST_SEED = 1_000_003  # test recordings draw from (TEST_SEED + seed, i), apart from (seed, i)
QUICK_MEMBERS = 2  # an ensemble's members with --quick (Context.train_ensemble)


@dataclass
class Context:
    """One experiment's run for one training seed: its folder, settings and report under construction.

    ``seed`` draws the recordings and the test episodes (the same for every training seed), ``train_seed``
    the model's initialisation and batches."""

    name: str
    title: str
    root: Path
    quick: bool
    seed: int
    log: Callable[[str], None]
    run: Path | None = None  # an existing run to evaluate instead of training the experiment's model
    primary: str = "cnmp"  # the label of the model that ``run`` stands for
    lines: list[str] = field(default_factory=list)
    results: dict = field(default_factory=dict)
    summary: list[dict] = field(default_factory=list)
    own_report: bool = False  # the experiment wrote report.md and results.json itself
    jobs: int = 1  # recordings' workers and test episodes side by side (cnmp_cli.parallel)
    backend: str = "loky"  # where those jobs run: local processes or a Ray cluster
    launcher: str = "local"  # where trainings run: this process, or submitit (slurm, submitit-local)
    train_seed: int = 0
    figures: list[tuple[str, str]] = field(default_factory=list)  # (file, caption) in ``out``
    variant: Variant | None = None  # a variant of the experiment's CNMP (None: the default)

    @property
    def folder(self) -> Path:
        """``OUT/<experiment>``: the recordings and the default's report across training seeds."""
        return self.root / self.name

    @property
    def reports(self) -> Path:
        """Where the report across training seeds goes: ``folder``, or a variant's
        ``folder/variants/<name>``."""
        return reports_folder(self.folder, self.variant and self.variant.name)

    @property
    def out(self) -> Path:
        """``reports/seed-<train_seed>``: this seed's report, figures and runs."""
        return self.reports / f"seed-{self.train_seed}"

    @property
    def trains_beside(self) -> bool:
        """Whether the models that exist only as a departure beside the CNMP (§7.1's experts) are trained:
        not beside a given run, nor in a variant's run."""
        return self.run is None and self.variant is None

    def record(
        self,
        task: str,
        n_demos=None,
        n_valid=None,
        task_args=None,
        file: str | None = None,
        seed: int | None = None,
        n_test: int = 0,
    ) -> DemoSet:
        """Record (or resume, or reuse) ``task``'s demos under ``OUT/<experiment>/data`` (``seed``: the
        recording's, default the experiment's); with an existing run, its own dataset (for the run's
        task)."""
        if self.run is not None and file is None and Run(self.run).task == task:
            self.log(f"  the demos of {self.run}: {Run(self.run).dataset}")
            return load_demos(Run(self.run).dataset)
        path = self.folder / "data" / f"{file or task}{'-quick' if self.quick else ''}.h5"
        t0 = time.perf_counter()
        rep = record(
            task,
            path,
            n_demos,
            n_valid,
            seed=self.seed if seed is None else seed,
            task_args=task_args,
            commit_every_s=5.0,
            workers=self.jobs,
            backend=self.backend,
            n_test=n_test,
        )
        self.log(f"  recorded {path} ({rep.recorded} new demos, {time.perf_counter() - t0:.0f} s)")
        return load_demos(path)

    def record_test(self, task: str, n_demos: int, task_args=None) -> DemoSet:
        """``n_demos`` test demos of ``task`` in ``data/test.h5`` under ``/mask/test``, drawn from the seed
        ``TEST_SEED`` + the experiment's: a stream apart from the training and validation demos (demo i of
        a recording draws from (seed, i)), used for the report only, never to pick a checkpoint or a
        setting (training refuses a file of test demos only)."""
        return self.record(task, 0, 0, task_args, file="test", seed=TEST_SEED + self.seed, n_test=n_demos)

    def train(
        self, demos: DemoSet, overrides: list[str], label: str = "cnmp", fewer: bool = False
    ) -> Predictor:
        """Train a CNMP on ``demos`` with the task's config plus ``overrides`` (and the variant's); its best
        model (the given run's, for the experiment's primary model, when evaluating an existing run).
        ``fewer``: the variant trains this model alone where the default trains an ensemble."""
        if self.run is not None and label == self.primary:
            run = Run(self.run)
            self.log(f"  evaluating {run.path} (not trained here)")
            self.results.setdefault("training", {})[label] = {
                "run": str(run.path),
                "given": True,
            }
            return Predictor.load(run.path)
        task = demos.task["name"]
        run_root = self.out / "runs" / label
        base = [
            f"task={task}",
            f"task.dataset={demos.path}",
            f"run_dir={run_root}",
            f"trainer.seed={self.train_seed}",
        ]
        if self.variant is not None:
            default, _ = compose_config([*base, *overrides])
            overrides = [*overrides, *self.variant.overrides]
        cfg, raw = compose_config([*base, *overrides])
        if self.variant is not None and not fewer and "training" not in self.results:  # its first CNMP
            has_params = bool(demos.by_role("param"))
            if not changes(default.model_dump(), cfg.model_dump(), has_params):
                raise NotADeparture(
                    f"--variant {self.variant.name}: changes nothing of {self.name}'s CNMP {label!r} "
                    f"({' '.join(self.variant.overrides) or 'one model'}): not one of its departures"
                )
        if self.launcher == "local":
            result = train(cfg, raw, overrides, log=self.log)
        else:
            result = submitted(train, (cfg, raw, overrides), self.launcher, self.out / "submitit" / label)
        self.log(
            f"  trained {label}: val_mae {result.best_val_mae:.4f} at step {result.best_step}/"
            f"{result.steps}, {result.wall_s:.0f} s"
        )
        self.results.setdefault("training", {})[label] = {
            "run": str(result.run_dir),
            "steps": result.steps,
            "best_val_mae": result.best_val_mae,
            "wall_s": result.wall_s,
            "overrides": overrides,
        }
        return Predictor.load(result.run_dir)

    def train_ensemble(self, demos: DemoSet, overrides: list[str], members: int) -> Predictor | Ensemble:
        """``members`` CNMPs (``QUICK_MEMBERS`` with --quick) trained on ``demos`` as ``train`` trains one,
        the first with this reproduction's training seed and member k with that seed + 1000 k (never
        another seed's), as one ``Ensemble``; one member (or a given run): ``train``'s model."""
        members = min(members, QUICK_MEMBERS) if self.quick else members
        fewer = self.variant is not None and self.variant.single and members > 1
        first = self.train(demos, overrides, fewer=fewer)
        if members == 1 or self.run is not None or fewer:
            return first
        rest = [
            self.train(demos, [*overrides, f"trainer.seed={self.train_seed + 1000 * k}"], f"cnmp-member-{k}")
            for k in range(1, members)
        ]
        return Ensemble([first, *rest])

    def evaluate(
        self,
        predictor: Predictor,
        task: str,
        episodes: list,
        *,
        condition_on: str = "sensors",
        halt: LoopPolicy | None = None,
    ) -> list:
        """``execute.evaluate`` of ``episodes`` (with the loop policy ``halt``, default ``LoopPolicy()``) with
        this reproduction's jobs side by side."""
        from cnmp_cli.execute import evaluate

        return evaluate(
            predictor, task, episodes, halt, condition_on=condition_on, jobs=self.jobs, backend=self.backend
        )

    def text(self, *paragraphs: str) -> None:
        for paragraph in paragraphs:
            self.lines += [paragraph, ""]

    def table(self, header: list[str], rows: list[list]) -> None:
        self.lines.append("| " + " | ".join(header) + " |")
        self.lines.append("| " + " | ".join("---" for _ in header) + " |")
        self.lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
        self.lines.append("")

    def figure(self, fig, file: str, caption: str) -> None:
        import matplotlib.pyplot as plt

        self.out.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(self.out / file, dpi=100)
        plt.close(fig)
        self.lines += [f"![{caption}]({file})", "", f"*{caption}*", ""]
        self.figures.append((file, caption))

    def compare(
        self,
        metric: str,
        cnmp: Part | tuple[Part, ...],
        thesis: str,
        baselines: dict[str, Part | tuple[Part, ...]] | None = None,
    ) -> None:
        """One row of the table across experiments: this seed's figure of the CNMP and of each baseline,
        each a ``stats`` part (a ``Count``, a ``Mean``, a verdict) or a tuple of parts."""
        cells = {"cnmp": cnmp, **(baselines or {})}
        self.summary.append(
            {"metric": metric, "thesis": thesis, "cells": {k: to_json(v) for k, v in cells.items()}}
        )

    def write(self, seconds: float) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        head = [
            f"# {self.title}",
            "",
            f"Run with {mode_text(self.quick)}, recording and test seed {self.seed}, training seed "
            f"{self.train_seed}, in {seconds:.0f} s.",
            "",
        ]
        if self.variant is not None:
            head += [variant_text(self.variant), ""]
        (self.out / "report.md").write_text("\n".join(head + self.lines))
        results = {
            **self.results,
            "summary": self.summary,
            "seconds": seconds,
            "quick": self.quick,
            "seed": self.seed,
            "train_seed": self.train_seed,
            "figures": self.figures,
            # a variant's run: its name and what it changed
            **(
                {}
                if self.variant is None
                else {"variant": self.variant.name, "variant_text": variant_text(self.variant)}
            ),
        }
        (self.out / "results.json").write_text(json.dumps(results, indent=1, default=_plain))
        return self.out / "report.md"


def seed_results(out: Path) -> dict:
    """A training seed's ``results.json`` in ``out``, with the figures its ``report.md`` shows where the
    file does not list them: [(file, caption)]."""
    results = json.loads((out / "results.json").read_text())
    if "figures" not in results:
        shown = re.findall(r"^!\[([^\]]*)\]\(([^)]+)\)$", (out / "report.md").read_text(), re.M)
        results["figures"] = [(file, caption) for caption, file in shown]
    return results


def write_across_seeds(
    folder: Path, title: str, quick: bool, seed: int, seeds: list[int], seconds: float
) -> list[dict]:
    """``folder/report.md`` and ``results.json`` across the training seeds ``seeds``, from each seed's
    ``folder/seed-<s>/results.json``: every summary figure with its interval and each seed's value, links
    to the seeds' reports and the first seed's figures, and the protocol that the seeds share (a
    CnmpError if they do not). Returns the combined summary rows."""
    runs = [seed_results(folder / f"seed-{s}") for s in seeds]
    unrecorded = [s for s, r in zip(seeds, runs, strict=True) if "protocol" not in r]
    if unrecorded and len(unrecorded) < len(seeds):
        raise CnmpError(
            f"{folder}: seed(s) {', '.join(map(str, unrecorded))} record no protocol in results.json (run "
            "by an older cnmp?): expected the seeds of one study, each recording the settings it ran with"
        )
    protocol = runs[0].get("protocol")
    differ = [
        s
        for s, r in zip(seeds, runs, strict=True)
        if (r.get("protocol"), r.get("variant")) != (protocol, runs[0].get("variant"))
    ]
    if differ:
        raise CnmpError(
            f"{folder}: seed(s) {', '.join(map(str, differ))} ran under another protocol than seed {seeds[0]}"
            " (see each seed-*/results.json): expected the seeds of one study, run with the same settings"
        )
    rows = combine_rows(seeds, [r["summary"] for r in runs])
    variant = runs[0].get("variant")
    lines = [
        f"# {title}",
        "",
        *([runs[0].get("variant_text") or f"Variant {variant}.", ""] if variant else []),
        f"Run with {mode_text(quick)}, recording and test seed {seed}, {len(seeds)} training "
        f"seed{'s' if len(seeds) > 1 else ''} ({', '.join(map(str, seeds))}), in {seconds:.0f} s (the "
        "seeds' own run times summed). Every "
        "seed's model is trained on the same recordings and evaluated on the same test episodes (where an "
        "experiment keeps test cases by the model's own runs, as §7.3 does, on cases drawn from the same "
        "sequence); each seed's report: " + ", ".join(f"[seed {s}](seed-{s}/report.md)" for s in seeds) + ".",
        "",
        "## Across training seeds",
        "",
        INTERVALS,
        "",
        "| figure | model | " + " | ".join(f"seed {s}" for s in seeds) + " | across seeds | thesis |",
        "| --- | --- | " + " | ".join("---" for _ in seeds) + " | --- | --- |",
    ]
    for row in rows:
        for label, per_seed in row["per_seed"].items():
            values = [per_seed_text(per_seed[str(s)]) for s in seeds]
            thesis = row["thesis"] if label == "cnmp" else ""
            lines.append(
                f"| {row['metric']} | {label} | " + " | ".join(values) + f" | {row[label]} | {thesis} |"
            )
    lines.append("")
    if runs[0]["figures"]:
        lines += [f"## The figures of training seed {seeds[0]}", ""]
        for file, caption in runs[0]["figures"]:
            lines += [f"![{caption}](seed-{seeds[0]}/{file})", "", f"*{caption}*", ""]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "report.md").write_text("\n".join(lines))
    results = {
        "summary": rows,
        "seeds": seeds,
        "n_seeds": len(seeds),
        "seed": seed,
        "seconds": seconds,
        "quick": quick,
        "reports": [f"seed-{s}/results.json" for s in seeds],
        "confidence": CONFIDENCE,
        "protocol": protocol,
        **({"variant": variant, "variant_text": runs[0].get("variant_text")} if variant else {}),
    }
    (folder / "results.json").write_text(json.dumps(results, indent=1))
    return rows


def rewrite_across_seeds(folder: Path) -> list[dict]:
    """``write_across_seeds`` again for the experiment folder ``folder``, from its seeds' results.json
    (the seeds, recording seed and run time as its ``results.json`` records them)."""
    across = json.loads((folder / "results.json").read_text())
    title = (folder / "report.md").read_text().splitlines()[0].removeprefix("# ")
    return write_across_seeds(
        folder, title, across["quick"], across["seed"], across["seeds"], across["seconds"]
    )


def mode_text(quick: bool) -> str:
    return "quick settings (`--quick`)" if quick else "full settings"


def _plain(value):
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return str(value)


@dataclass
class Experiment:
    name: str
    section: str
    title: str
    run: Callable[[Context], None]
    primary: str = "cnmp"  # the model ``cnmp reproduce EXP --run RUN`` replaces
    trains_cnmp: bool = True  # false: no CNMP, so no variant of one (chapter 3's learners)


EXPERIMENTS: dict[str, Experiment] = {}


def experiment(name: str, section: str, title: str, primary: str = "cnmp", trains_cnmp: bool = True):
    """Register an experiment function under ``name``."""

    def register(fn: Callable[[Context], None]) -> Callable[[Context], None]:
        EXPERIMENTS[name] = Experiment(name, section, title, fn, primary, trains_cnmp)
        return fn

    return register


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def member_count(predictor: Predictor | Ensemble) -> int:
    """How many CNMPs ``predictor`` averages: an ``Ensemble``'s members, or 1 (recorded in a protocol)."""
    return len(predictor.members) if isinstance(predictor, Ensemble) else 1


def cnmp_words(predictor: Predictor | Ensemble, sweep: str, variant: Variant | None = None) -> str:
    """The CNMP as a report names it: ``train_ensemble``'s ensemble (chosen on the sweep page ``sweep``),
    the one model of a ``variant`` that trains one, or the one model of a given run (``--run``)."""
    if isinstance(predictor, Ensemble):
        others = ", ".join(f"s + {1000 * k}" for k in range(1, member_count(predictor)))
        return (
            f"an ensemble of {member_count(predictor)} CNMPs (this training seed s and {others}, predicting "
            f"the moment-matched Gaussian of their mixture; {sweep})"
        )
    if variant is not None:
        return f"one CNMP (`--variant {variant.name}`), not the ensemble the default trains"
    return "the given run's model (one CNMP, not the ensemble the experiment trains)"


def quick_steps(ctx: Context, steps: int) -> list[str]:
    """``trainer.steps`` for --quick runs; the task config's otherwise."""
    return [f"trainer.steps={steps}"] if ctx.quick else []
