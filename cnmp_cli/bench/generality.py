"""``cnmp bench generality``: the CNMP with the packaged defaults (``data=FILE``) on every set of the
development suite (``cnmp_cli.bench.demo_sets``), against the baselines of ``cnmp compare``, each sized by
leave-one-out over the set's training demos, on the set's test demos observed at their start, and at their
start and midpoint. Several training seeds; the baselines do not depend on them.

The yardstick is the issue's: against the shifted mean, the share of (set, conditioning) pairs where the
CNMP's mean error is lower and the geometric mean over the pairs of the error ratio CNMP / shifted mean;
against the best of all baselines in each test demo, and in each pair, the geometric mean of that ratio.
Beside the CNMP with the packaged defaults, the thesis's network (``REFERENCE_OVERRIDES``: no prior, every
step) is trained on every set and seed and measured the same way.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from functools import partial
from pathlib import Path

import numpy as np

from cnmp_cli.bench.demo_sets import RECORDED, SYNTHETIC, TEST, VALID, write_recorded, write_synthetic
from cnmp_cli.compare import (
    CNMP,
    Conditioning,
    baseline_view,
    evaluate,
    file_config,
    size_baselines,
    split_demos,
    train_on_file,
)
from cnmp_cli.compare.sizing import FAMILIES, Sized, setting_text
from cnmp_cli.config import Config, validate
from cnmp_cli.data.format import load_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.parallel import ordered
from cnmp_cli.train.loop import patience_over_at

CONDITIONINGS = ("start", "start+mid")
SHIFTED = "shifted mean"
REFERENCE = "thesis CNMP"  # the thesis's network beside the defaults' departures, as a model of the cases
REFERENCE_OVERRIDES = ["model.prior=none", "trainer.patience=null"]
QUICK_SETS = ("start-offsets", "goal-parameter")
QUICK_OVERRIDES = ["trainer.steps=300", "trainer.val_every=100"]
SPLITS = ("valid", "test")
QUICK_TRIES = 2  # --quick: each baseline chooses among its first two settings
TARGETS = {"pairs_better": 0.8, "ratio_shifted": 0.8, "ratio_best": 1.0, "ratio_best_pair": 1.0}
SIZED: dict[tuple, dict] = {}  # (demo file's sha256, conditioning, tries) -> size_unit's choices


def suite(folder: Path, quick: bool = False) -> list[tuple[str, str, Path]]:
    """(name, description, demo file) of every set, made in ``folder`` (reused when made before)."""
    sets = []
    for spec in SYNTHETIC:
        if not quick or spec.name in QUICK_SETS:
            sets.append((spec.name, spec.description, write_synthetic(spec, folder / f"{spec.name}.h5")))
    if not quick:
        for task in RECORDED:
            sets.append(
                (
                    task,
                    f"the thesis's {task} task, recorded, then varied as the synthetic sets",
                    write_recorded(task, folder / f"{task}.h5"),
                )
            )
    return sets


def train_unit(
    unit: tuple[str, Path, int], folder: Path, overrides: list[str], label: str = "seed"
) -> tuple[Path, float]:
    """One set's CNMP of one training seed, with the packaged defaults and ``overrides``, in
    ``runs/<set>/<label>-<seed>``: its run folder and training time. A complete run made before with the
    same overrides, model and trainer settings (the packaged defaults may have changed since) on the same
    file (its sha256 in ``data.sha256`` beside the runs) is taken as it is (an interrupted bench goes on
    where it stopped)."""
    name, file, seed = unit
    overrides = [f"trainer.seed={seed}", *overrides]
    where = folder / "runs" / name / f"{label}-{seed}"
    trained_on, digest = where / "data.sha256", _digest(file)
    done = complete_run(where / "runs", overrides, file_config(file, where, overrides)[0])
    if done is not None and trained_on.exists() and trained_on.read_text() == digest:
        return done
    start = time.perf_counter()
    run = train_on_file(file, where, overrides, log=lambda message: None)
    trained_on.write_text(digest)
    return run, time.perf_counter() - start


def _digest(file: Path) -> str:
    return hashlib.sha256(file.read_bytes()).hexdigest()


def size_unit(unit: tuple[Path, Path, str], tries: int | None) -> dict[str, tuple]:
    """The baselines of (demo file, a run on it, conditioning) sized by leave-one-out over the file's
    training demos: each one's (setting, settings tried, their errors), which a worker sends back."""
    from cnmp_cli.predict import load_predictor

    file, run, cond = unit
    train, _ = split_demos(load_demos(file), "test", 0, run)
    sized, _ = size_baselines(
        train, load_predictor(run), Conditioning.parse(cond), log=lambda message: None, tries=tries
    )
    return {name: (s.setting, s.tried, s.loo_errors) for name, s in sized.items()}


def refit(chosen: dict[str, tuple], train: list, predictor) -> dict[str, Sized]:
    """The baselines that ``size_unit`` chose, each fitted with its setting on all ``train`` demos."""
    view = baseline_view(train, predictor.channels, bool(predictor.spec.param_channels))
    families = {f.name: f for f in FAMILIES}
    return {
        name: Sized(families[name], setting, tried, errors, families[name].fit(view, setting))
        for name, (setting, tried, errors) in chosen.items()
    }


def complete_run(runs: Path, overrides: list[str], expected: Config) -> tuple[Path, float] | None:
    """The newest run under ``runs`` if it was started with ``overrides``, trained with the model and
    trainer settings of ``expected`` (a key added since takes its default) and ran to its end (all its
    steps, or stopped by trainer.patience), with its training time; else None."""
    from cnmp_cli import run as run_folder

    try:
        path = run_folder.find_run(runs)
        run = run_folder.Run(path)
        history = run_folder.overrides_history(path)
        info = json.loads((path / f"{run_folder.LAST}.json").read_text())["info"]
        stored = validate(run.config, str(path / run_folder.CONFIG))
    except (CnmpError, OSError, ValueError, KeyError):
        return None
    if (_effective(stored.model), stored.trainer) != (_effective(expected.model), expected.trainer):
        return None
    trainer = stored.trainer
    stopped = patience_over_at(info["step"], info["best_step"], trainer.patience, trainer.val_every)
    finished = info["step"] >= trainer.steps or stopped
    if len(history) != 1 or history[0]["overrides"] != overrides or not finished:
        return None
    return path, float(info["elapsed_s"])


def _effective(model):
    """A model config with ``start_at_prior`` false where it does nothing (no prior)."""
    return model.model_copy(update={"start_at_prior": False}) if model.prior == "none" else model


def bench_generality(
    out: Path,
    seeds: int = 3,
    quick: bool = False,
    jobs: int = 1,
    overrides: list[str] = (),
    splits: tuple[str, ...] = SPLITS,
    log=print,
    reference: bool = True,
) -> dict:
    """Run the suite into ``out/generality`` and write ``out/generality.md`` and ``.json``: every case's
    errors on ``splits``, the per-set and overall figures per split and the baselines' chosen sizes.
    ``overrides``: Hydra overrides of every training; ``splits=("valid",)`` to choose among candidate
    defaults without reading a test demo; ``reference``: the thesis's network beside them (the same
    overrides, then ``REFERENCE_OVERRIDES``)."""
    from cnmp_cli.predict import load_predictor

    folder = out / "generality"
    sets = suite(folder / "data", quick)
    units = [(name, file, seed) for name, _, file in sets for seed in range(seeds)]
    every = [*(QUICK_OVERRIDES if quick else []), *overrides]
    log(f"training {len(units)} CNMPs ({len(sets)} sets x {seeds} seeds), {jobs} side by side")
    done = ordered(partial(train_unit, folder=folder, overrides=every), units, jobs)
    trained = dict(zip(((n, s) for n, _, s in units), done, strict=True))
    thesis = {}
    if reference:
        log(f"training {len(units)} of the thesis's CNMPs ({' '.join(REFERENCE_OVERRIDES)}) beside them")
        train = partial(train_unit, folder=folder, overrides=[*every, *REFERENCE_OVERRIDES], label="thesis")
        thesis = dict(zip(((n, s) for n, _, s in units), ordered(train, units, jobs), strict=True))
    tries = QUICK_TRIES if quick else None
    digests = {name: _digest(file) for name, _, file in sets}  # each file hashed once for the cache
    keys = {(name, cond): (digests[name], cond, tries) for name, _, _ in sets for cond in CONDITIONINGS}
    missing = {
        keys[name, cond]: (file, trained[name, 0][0], cond)
        for name, _, file in sets
        for cond in CONDITIONINGS
        if keys[name, cond] not in SIZED
    }
    log(f"sizing the baselines of {len(missing)} (set, conditioning) pairs, {jobs} side by side")
    pairs = list(missing.values())
    SIZED.update(zip(missing, ordered(partial(size_unit, tries=tries), pairs, jobs), strict=True))
    cases, sizes, train_s, steps = [], {}, {}, {}
    for name, _, file in sets:
        demos = load_demos(file)
        predictors = [load_predictor(trained[name, seed][0]) for seed in range(seeds)]
        references = [load_predictor(thesis[name, seed][0]) for seed in range(seeds)] if thesis else []
        train_s[name] = [trained[name, seed][1] for seed in range(seeds)]
        steps[name] = [steps_run(trained[name, seed][0]) for seed in range(seeds)]
        for cond in CONDITIONINGS:
            conditioning = Conditioning.parse(cond)
            train, _ = split_demos(demos, "test", 0, trained[name, 0][0])
            sized = refit(SIZED[keys[name, cond]], train, predictors[0])
            sizes.setdefault(name, {})[cond] = {b: setting_text(s.setting) for b, s in sized.items()}
            for split in splits:
                _, chosen = split_demos(demos, split, 0, trained[name, 0][0])
                baselines, _ = evaluate(predictors[0], sized, chosen, conditioning)  # the same for every seed
                for seed, predictor in enumerate(predictors):
                    own = evaluate(predictor, {}, chosen, conditioning)[0] if seed else {}
                    errors = baselines | own  # this seed's CNMP, the baselines' errors once
                    if references:
                        errors[REFERENCE] = evaluate(references[seed], {}, chosen, conditioning)[0][CNMP]
                    for i, demo in enumerate(chosen):
                        case = {"set": name, "cond": cond, "split": split, "seed": seed, "demo": demo.name}
                        cases.append(case | {"errors": {m: float(e[i]) for m, e in errors.items()}})
        log(f"  {name}: {len(train)} training demos")
    results = {
        "seeds": seeds,
        "quick": quick,
        "overrides": list(overrides),
        "splits": list(splits),
        "conditionings": list(CONDITIONINGS),
        "valid_demos": VALID,
        "test_demos": TEST,
        "targets": TARGETS,
        "confidence_pct": 95,
        "sets": [
            {"name": n, "description": d, "train": len(load_demos(f).split("train")), "file": f.name}
            for n, d, f in sets
        ],
        "sizes": sizes,
        "train_s": train_s,
        "steps_run": steps,
        "reference": REFERENCE_OVERRIDES if thesis else None,
        "reference_train_s": {n: [thesis[n, s][1] for s in range(seeds)] for n, _, _ in sets}
        if thesis
        else {},
        "pairs": {split: pair_figures([c for c in cases if c["split"] == split]) for split in splits},
        "overall": {
            split: overall_figures([c for c in cases if c["split"] == split], seeds) for split in splits
        },
        "overall_reference": {
            split: overall_figures([c for c in cases if c["split"] == split], seeds, REFERENCE)
            for split in splits
        }
        if thesis
        else {},
        "cases": cases,
    }
    (out / "generality.json").write_text(json.dumps(results, indent=1))
    (out / "generality.md").write_text(markdown(results))
    return results


def steps_run(run: Path) -> int:
    """The steps a run trained (its ``last`` checkpoint's)."""
    return int(json.loads((run / "last.json").read_text())["info"]["step"])


def _geo(values) -> float:
    return float(math.exp(np.mean(np.log(np.maximum(values, 1e-12)))))


def pair_figures(cases: list[dict], model: str = CNMP) -> list[dict]:
    """Per (set, conditioning), over its seeds and test demos: each model's mean error, the best baseline
    (lowest mean error), ``model``'s wins over the shifted mean and its geometric-mean ratios."""
    rows = []
    for key in dict.fromkeys((c["set"], c["cond"]) for c in cases):
        group = [c["errors"] for c in cases if (c["set"], c["cond"]) == key]
        models = list(group[0])
        mean = {m: float(np.mean([g[m] for g in group])) for m in models}
        baselines = [m for m in models if m not in (CNMP, REFERENCE)]
        best = min(baselines, key=mean.get)
        cnmp = np.array([g[model] for g in group])
        per_case_best = np.array([min(g[m] for m in baselines) for g in group])
        shifted = np.array([g[SHIFTED] for g in group])
        rows.append(
            {
                "set": key[0],
                "cond": key[1],
                "mean": mean,
                "best_baseline": best,
                "wins_shifted": int(np.sum(cnmp < shifted)),
                "cases": len(group),
                "ratio_shifted": mean[model] / mean[SHIFTED],
                "ratio_best_baseline": mean[model] / mean[best],
                "geo_ratio_best_per_case": _geo(cnmp / per_case_best),
            }
        )
    return rows


def overall_figures(cases: list[dict], seeds: int, model: str = CNMP) -> dict:
    """The issue's figures of ``model`` per training seed (over every (set, conditioning) pair) and their
    mean; ``ratio_best_pair``: against the baseline best in each pair (knowing which fits each set)."""
    from cnmp_cli.experiments.stats import t_interval

    per_seed = []
    for seed in range(seeds):
        pairs = pair_figures([c for c in cases if c["seed"] == seed], model)
        per_seed.append(
            {
                "pairs_better": float(np.mean([p["ratio_shifted"] < 1 for p in pairs])),
                "ratio_shifted": _geo([p["ratio_shifted"] for p in pairs]),
                "ratio_best": _geo([p["geo_ratio_best_per_case"] for p in pairs]),
                "ratio_best_pair": _geo([p["ratio_best_baseline"] for p in pairs]),
                "cases_better": float(np.mean([p["wins_shifted"] / p["cases"] for p in pairs])),
            }
        )
    return {
        key: {
            "per_seed": [s[key] for s in per_seed],
            "mean_half": list(t_interval([s[key] for s in per_seed])),
        }
        for key in per_seed[0]
    }


def _cell(figure: dict, digits: int = 2, percent: bool = False) -> str:
    scale, unit = (100, " %") if percent else (1, "")
    mean, half = figure["mean_half"]
    seeds = ", ".join(f"{v * scale:.{digits}f}" for v in figure["per_seed"])
    spread = "" if half is None else f" ± {half * scale:.{digits}f}"
    return f"{mean * scale:.{digits}f}{spread}{unit} ({seeds})"


def markdown(results: dict) -> str:
    """generality.md: the overall figures against the targets (valid beside test, the thesis's network
    beside the defaults where it ran), the per-set table of the last split (test, unless only valid was
    run), the sets."""
    overall, seeds, splits = results["overall"], results["seeds"], results["splits"]
    command = f"cnmp bench generality --seeds {seeds}{' --quick' if results['quick'] else ''}"
    command += "".join(f" --override {o}" for o in results["overrides"])
    command += " --split valid" if splits == ["valid"] else ""
    lines = [
        "# Generality: the packaged defaults on the development suite",
        "",
        f"`{command}` (this file and generality.json, every case's errors). The CNMP is trained on each "
        "set with the packaged defaults (`cnmp train data=FILE`), once per training seed; the baselines of "
        "`cnmp compare` are sized by leave-one-out over the set's training demos. Each set's valid and "
        "test demos are observed at their start, and at their start and midpoint, as in `cnmp compare`. "
        "Error: mean absolute error over a demo's phases and SM dims. A figure is the mean over the "
        "seeds ± the half-width of its 95 % t interval, then each seed's value. The valid demos also "
        "chose each CNMP's best checkpoint (from their start), so its valid figures lean its way.",
    ]
    reference = results.get("overall_reference") or {}
    columns = [(split, overall[split]) for split in splits]
    if reference:
        lines += [
            "",
            f"Beside it, the thesis's network ({REFERENCE}: the same training with "
            f"`{' '.join(results['reference'])}`, no prior and every step) on the same sets, seeds and "
            "demos.",
        ]
        columns += [(f"{REFERENCE}, {split}", reference[split]) for split in splits]
    lines += [
        "",
        f"| figure | {' | '.join(name for name, _ in columns)} | target |",
        f"| --- | {' | '.join('---' for _ in columns)} | --- |",
    ]
    rows = [
        (
            "pairs_better",
            "(set, conditioning) pairs where the CNMP's mean error is below the shifted mean's",
            0,
            True,
        ),
        ("ratio_shifted", "geometric mean over the pairs of CNMP / shifted mean (mean errors)", 2, False),
        ("ratio_best", "geometric mean of CNMP / the best baseline in each demo", 2, False),
        (
            "ratio_best_pair",
            "geometric mean over the pairs of CNMP / the pair's best baseline (the best on that split: an "
            "oracle)",
            2,
            False,
        ),
        ("cases_better", "demos where the CNMP beats the shifted mean (mean over the pairs)", 0, True),
    ]
    for key, text, digits, percent in rows:
        target = TARGETS.get(key)
        goal = "" if target is None else (f"≥ {target * 100:.0f} %" if percent else f"≤ {target}")
        cells = [_cell(figures[key], digits, percent) for _, figures in columns]
        lines.append(f"| {text} | {' | '.join(cells)} | {goal} |")
    lines += [
        "",
        f"## Per set, {splits[-1]} split (all seeds pooled)",
        "",
        "| set | observed at | CNMP | "
        + (f"{REFERENCE} | " if reference else "")
        + "shifted mean | best baseline (its error) | CNMP better than shifted "
        "mean | CNMP / shifted mean (valid) | CNMP / best per demo (geo. mean) | sizes chosen |",
        "| --- | --- | --- | " + ("--- | " if reference else "") + "--- | --- | --- | --- | --- | --- |",
    ]
    valid = {(p["set"], p["cond"]): p for p in results["pairs"]["valid"]}
    for p in results["pairs"][splits[-1]]:
        chosen = "; ".join(f"{b}: {s}" for b, s in results["sizes"][p["set"]][p["cond"]].items() if s)
        lines.append(
            f"| {p['set']} | {p['cond']} | {p['mean'][CNMP]:.4f} | "
            + (f"{p['mean'][REFERENCE]:.4f} | " if reference else "")
            + f"{p['mean'][SHIFTED]:.4f} | "
            f"{p['best_baseline']} ({p['mean'][p['best_baseline']]:.4f}) | "
            f"{p['wins_shifted']}/{p['cases']} | {p['ratio_shifted']:.2f} "
            f"({valid[p['set'], p['cond']]['ratio_shifted']:.2f}) | {p['geo_ratio_best_per_case']:.2f} | "
            f"{chosen} |"
        )
    lines += [
        "",
        "## The sets",
        "",
        "| set | training demos | what it is | steps run, training time (s) per seed |"
        + (f" {REFERENCE}: training time (s) per seed |" if reference else ""),
    ]
    lines += ["| --- | --- | --- | --- |" + (" --- |" if reference else "")]
    for s in results["sets"]:
        runs = zip(results["steps_run"][s["name"]], results["train_s"][s["name"]], strict=True)
        times = ", ".join(f"{n} in {t:.0f}" for n, t in runs)
        row = f"| {s['name']} | {s['train']} | {s['description']} | {times} |"
        if reference:
            row += f" {', '.join(f'{t:.0f}' for t in results['reference_train_s'][s['name']])} |"
        lines.append(row)
    lines += [
        "",
        f"Every synthetic set is made from its seed by `cnmp_cli/bench/demo_sets.py` ({VALID} validation and "
        f"{TEST} test demos each); the recorded ones by `cnmp record` at the size given there, their motor "
        "channels then varied as the synthetic sets' are. The LASA "
        "handwriting set is not in the suite. Training times are of trainings run side by side with "
        "`--jobs`, each on one thread.",
        "",
    ]
    return "\n".join(lines)
