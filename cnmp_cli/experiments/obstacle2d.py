"""§7.1: two modes of one skill, obstacle avoidance; the CNMP against ProMP, GMR and DMP."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnmp_cli.baselines import PROMP_BASIS, PROMP_SIGMA, DMPBaseline, GMRBaseline, ProMPBaseline
from cnmp_cli.experiments.metrics import avoids_obstacle, distance_to_nearest_demo
from cnmp_cli.experiments.report import Context, experiment, pct, pyplot, quick_steps
from cnmp_cli.experiments.stats import Count
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.run import Run
from cnmp_cli.tasks.synthetic import Obstacle2D

# the validation conditions: drawn as the test ones, from another stream (never the test draw's, --seed); the
# settings of conf/task/obstacle2d.yaml and the experts column were chosen on the first 300 of them
# (studies/obstacle2d/conditions.py)
VALIDATION_SEED = 1000
VALIDATION_CONDITIONS = 300
GAP_POINTS = 99  # conditions across the gap between the modes, at the start and at the end
QUICK_GAP_POINTS = 19  # with --quick (the DMPs' rollouts make most of the scan's time)
# the "experts" column, chosen on validation conditions (docs/sweeps/obstacle2d-experts.md): model.experts,
# and the run's final weights as its model (validated once, at the last step) rather than its best val_mae's
EXPERTS = 2
EXPERTS_OVERRIDES = [f"model.experts={EXPERTS}", "trainer.val_every=${trainer.steps}"]
MODEL_NAMES = ("CNMP", "experts", "ProMP", "GMR", "DMP")
CONDITIONED = ("CNMP", "experts", "ProMP", "GMR")  # the models that can be conditioned on a via-point
BASELINES = ("experts", "ProMP", "GMR")  # the conditioned models beside the CNMP in the table across
NAMED_CONDITIONS = {  # the thesis's conditions of Figure 7.2: label -> (t, (x, y))
    "avoiding point (t=0.5, x=0.5, y=0.45)": (0.5, np.array([0.5, 0.45])),
    "intermediate (t=0.2, x=0.2, y=-0.37)": (0.2, np.array([0.2, -0.37])),
    "end (t=1, x=1, y=0.13)": (1.0, np.array([1.0, 0.13])),
}
THESIS_VERDICTS = {"CNMP": ("avoids", "avoids", "avoids"), "ProMP": ("avoids", "fails", "fails")}


@dataclass
class Models:
    """The CNMP, the CNMP of ``EXPERTS`` experts (None beside a given run and in a variant's run) and the
    baselines fitted to the training demos, and those demos on the query phases."""

    cnmp: Predictor
    experts: Predictor | None
    promp: ProMPBaseline
    dmp: DMPBaseline
    gmr: GMRBaseline
    t: np.ndarray  # (300,) the query phases
    demo_paths: list[np.ndarray]  # each (len(t), 2): a training demo's (x, y) at t

    def names(self, among: tuple[str, ...] = MODEL_NAMES) -> tuple[str, ...]:
        """The models of ``among`` that this report has (no experts beside a given run, nor in a variant)."""
        return tuple(m for m in among if m != "experts" or self.experts is not None)

    def predict(self, model: str, tc: float, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray | None] | None:
        """``model``'s mean (len(t), 2) and sd (len(t), 2; None where the model gives none) conditioned on
        (``tc``, ``xy`` (2,)); None for the DMP off the start and the goal."""
        t = self.t
        if model in ("CNMP", "experts"):  # the experts' mean and sd: the most probable expert's
            cnmp = self.cnmp if model == "CNMP" else self.experts
            p = cnmp.predict([Observation(tc, {"x": xy[:1], "y": xy[1:]})], t)
            return p.mean, p.std
        if model == "ProMP":
            return self.promp.predict([(tc, xy, np.ones(2))], t)
        if model == "GMR":
            return self.gmr.predict([(tc, xy, np.ones(2))], t), None
        if tc in (0.0, 1.0):  # a DMP is conditioned by its start or goal only
            return self.dmp.predict(xy if tc == 0 else None, xy if tc == 1 else None, t), None
        return None


RANDOM_HEADER = [
    "model",
    "avoid the obstacle",
    "among the demos",
    "between the modes",
    "distance to nearest demo (median)",
    "(max)",
]


@dataclass
class RandomConditions:
    """How the models fared at the random conditions between the demonstrations."""

    n: int  # conditions
    drawn: int  # draws for them (those inside the obstacle were drawn again)
    between_modes: int  # conditions between the modes
    stats: dict[str, dict]  # per model: avoided (in all, among the demos, between the modes), distances

    def split(self, model: str) -> tuple[Count, Count]:
        """``model``'s conditions avoided among the demos and between the modes, each of how many."""
        stats, n, n_gap = self.stats[model], self.n, self.between_modes
        return Count(stats["avoided_among_demos"], n - n_gap), Count(stats["avoided_between_modes"], n_gap)


def fit_models(predictor: Predictor, experts: Predictor | None, channels: list, train_demos: list) -> Models:
    """The ProMP, DMP and GMR fitted to ``train_demos``, beside the CNMP ``predictor`` and the CNMP of
    several experts ``experts``."""
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    t = np.linspace(0.0, 1.0, 300)
    demo_paths = [
        np.stack([np.interp(t, p, y[:, k]) for k in range(2)], 1) for p, y in zip(phases, paths, strict=True)
    ]
    promp, dmp, gmr = ProMPBaseline(phases, paths), DMPBaseline(phases, paths), GMRBaseline(phases, paths)
    return Models(predictor, experts, promp, dmp, gmr, t, demo_paths)


@experiment("obstacle2d", "§7.1", "§7.1 Multiple modes of one skill: obstacle avoidance, CNMP against ProMP")
def _obstacle2d(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record("obstacle2d")
    predictor = ctx.train(demos, quick_steps(ctx, 1500))
    experts = (  # beside a given run (--run), or in a variant's run, only the CNMP is evaluated
        ctx.train(demos, [*quick_steps(ctx, 1500), *EXPERTS_OVERRIDES], "experts")
        if ctx.trains_beside
        else None
    )
    train_demos = demos.split("train")
    models = fit_models(predictor, experts, demos.sm_channels, train_demos)
    rows, outcome, fig = _named_conditions(plt, models)
    _write_protocol(ctx, predictor, len(train_demos), models)
    ctx.text("## The thesis's conditions (Figure 7.2)")
    ctx.table(["model", *NAMED_CONDITIONS, "thesis (same order)"], rows)
    ctx.figure(
        fig, "figure_7_2.png", "Figure 7.2: the predicted mean (black: avoids, red: collides) and ±1 sd"
    )
    sides = [d.scene.get("side") for d in train_demos]
    valid = _random_conditions_section(
        ctx, models, sides, 60 if ctx.quick else VALIDATION_CONDITIONS, VALIDATION_SEED, "validation"
    )
    at_random = _random_conditions_section(ctx, models, sides, 20 if ctx.quick else 100, ctx.seed, "test")
    gap_stats = _mode_gap_section(ctx, models, sides)
    ctx.results.update(
        {
            "named": {f"{m}: {c}": v for (m, c), v in outcome.items()},
            "random": at_random.stats,
            "random_conditions": {
                "n": at_random.n,
                "drawn": at_random.drawn,
                "seed": ctx.seed,
                "between_modes": at_random.between_modes,
            },
            "random_valid": valid.stats,
            "random_valid_conditions": {
                "n": valid.n,
                "drawn": valid.drawn,
                "seed": VALIDATION_SEED,
                "between_modes": valid.between_modes,
            },
            "mode_gap": gap_stats,
        }
    )
    _compare_with_thesis(ctx, outcome, valid, at_random, models.names(BASELINES))


def _named_conditions(
    plt, models: Models
) -> tuple[list[list[str]], dict[tuple[str, str], bool | None], object]:
    """Every model at the thesis's conditions: the table's rows, whether each (model, condition) avoids the
    obstacle (None: the model cannot be conditioned there) and Figure 7.2."""
    rows, outcome = [], {}
    fig, axes = plt.subplots(
        len(models.names()), 3, figsize=(12, 3 * len(models.names())), sharex=True, sharey=True
    )
    for j, (label, (tc, xy)) in enumerate(NAMED_CONDITIONS.items()):
        for i, model in enumerate(models.names()):
            ax = axes[i, j]
            Obstacle2D().draw(ax)
            for d in models.demo_paths:
                ax.plot(d[:, 0], d[:, 1], color="0.7", lw=0.8)
            pred = models.predict(model, tc, xy)
            if pred is None:
                ax.text(0.5, 0.0, "cannot condition\non a via-point", ha="center", va="center")
                outcome[(model, label)] = None
            else:
                mean, std = pred
                if std is not None:
                    ax.fill_between(
                        mean[:, 0], mean[:, 1] - std[:, 1], mean[:, 1] + std[:, 1], color="k", alpha=0.15
                    )
                ok = avoids_obstacle(mean)
                outcome[(model, label)] = ok
                ax.plot(mean[:, 0], mean[:, 1], color="k" if ok else "tab:red", lw=1.6)
            ax.plot(*xy, "ko")
            ax.set_aspect("equal")
            ax.set_title(f"{model}: {label}", fontsize=8)
    for model in models.names():
        verdicts = [outcome[(model, label)] for label in NAMED_CONDITIONS]
        rows.append(
            [model]
            + ["n/a" if v is None else ("avoids" if v else "**collides**") for v in verdicts]
            + [" / ".join(THESIS_VERDICTS.get(model, ("-",) * 3))]
        )
    return rows, outcome, fig


def _write_protocol(ctx: Context, predictor: Predictor, n_train: int, models: Models) -> None:
    """results.json's protocol and the report's text on how each model was made."""
    config = predictor.spec.config
    training = ctx.results["training"]["cnmp"]
    trainer = Run(training["run"]).config.get("trainer", {})
    bend, obs = trainer.get("bend_noise", 0.0), trainer.get("obs_noise", 0.0)
    ctx.results["protocol"] = {
        "train_demos": n_train,
        "encoder_layers": config.encoder_layers,
        "query_layers": config.query_layers,
        "hidden": config.hidden,
        "promp_basis": PROMP_BASIS,
        "promp_sigma": PROMP_SIGMA,
        "gmr_components": models.gmr.n_components,
        "steps": trainer.get("steps"),
        "bend_noise": bend,
        "bend_nearest": bool(trainer.get("bend_nearest")),
        "obs_noise": obs,
        "value_init": config.value_init,
        "experts": EXPERTS if models.experts is not None else None,
        "experts_overrides": EXPERTS_OVERRIDES if models.experts is not None else None,
    }
    nearest = " on the demo nearest to the bent observation (`trainer.bend_nearest`)"
    nearest = nearest if trainer.get("bend_nearest") else ""
    steep = f", first-layer units steep on the observed values (`model.value_init` {config.value_init:g})"
    steep = steep if config.value_init else ""
    source = (
        "the given run's config"
        if training.get("given")
        else "the training's config, `conf/task/obstacle2d.yaml` over the defaults, chosen on validation "
        "conditions in `docs/sweeps/obstacle2d-noise.md`"
    )
    ctx.text(
        f"{n_train} training demonstrations (above and below the obstacle, "
        f"`cnmp record obstacle2d`) train the CNMP (encoder {config.encoder_layers} x {config.hidden}, "
        "query network "
        f"{config.query_layers} x {config.hidden}; trained {trainer.get('steps')} steps with bend noise "
        f"{bend:g}{nearest} and observation noise {obs:g}{steep}: {source}), "
        f"a ProMP ({PROMP_BASIS} basis functions, sigma "
        f"{PROMP_SIGMA:g}), a GMR ({models.gmr.n_components}-component "
        "mixture over whole demos) and DMPs (start/goal conditioning only: the DMP of the demo that "
        "starts, or ends, nearest the condition runs from it, so that it follows the conditioned mode).",
    )


def _random_conditions_section(
    ctx: Context, models: Models, sides: list[str], n: int, seed: int, kind: str
) -> RandomConditions:
    """The report's section on ``n`` random ``kind`` ("validation" or "test") conditions between the
    demonstrations, drawn from ``seed`` (``sides``: each training demo's mode, "above" or "below"): its
    text and table, and how the models fared."""
    demo_paths, t = models.demo_paths, models.t
    conditions, drawn = random_conditions(demo_paths, t, n, seed)
    n = len(conditions)
    gap = [between_modes(tc, xy[1], demo_paths, sides, t) for tc, xy in conditions]
    n_gap = sum(gap)
    random_rows, stats = [], {}
    for model in models.names(CONDITIONED):
        means = [models.predict(model, tc, xy)[0] for tc, xy in conditions]
        ok = [avoids_obstacle(m) for m in means]
        avoided = int(sum(ok))
        avoided_gap = int(sum(o for o, g in zip(ok, gap, strict=True) if g))
        avoid = avoided / n
        dist = [distance_to_nearest_demo(m, demo_paths) for m in means]
        stats[model] = {
            "avoided": avoided,
            "avoid_fraction": avoid,
            "avoided_among_demos": avoided - avoided_gap,
            "avoided_between_modes": avoided_gap,
            "distance_median": float(np.median(dist)),
            "distance_max": max(dist),
        }
        random_rows.append(
            [
                model,
                pct(avoid),
                f"{avoided - avoided_gap}/{n - n_gap}",
                f"{avoided_gap}/{n_gap}",
                f"{np.median(dist):.3f}",
                f"{max(dist):.3f}",
            ]
        )
    if kind == "validation":
        ctx.text(
            f"## {n} random validation conditions",
            f"Drawn as the test conditions below are, from another stream (seed {seed}, never the test "
            f"draw's: {drawn} draws for {n} conditions). The task's settings and the experts column were "
            "chosen on the first 300 of them (`docs/sweeps/obstacle2d-noise.md`, "
            "`docs/sweeps/obstacle2d-experts.md`), so a gap between these figures and the test's shows "
            "selection.",
        )
        ctx.table(RANDOM_HEADER, random_rows)
        return RandomConditions(n, drawn, n_gap, stats)
    ctx.text(
        f"## {n} random test conditions between the demonstrations",
        "Each is drawn uniformly in t in [0, 1] and, at that t, uniformly in y between the lowest and the "
        "highest training demo (x as the demos have it at t); a draw inside the obstacle, which no path "
        f"through it can avoid, is drawn again ({drawn} draws for {n} conditions, seed {seed}). The DMP is "
        "left out (it cannot be conditioned on a via-point). Distance: mean pointwise distance of the "
        "predicted mean to the nearest demonstration."
        + (
            f" *experts*: the CNMP of {EXPERTS} experts (`{' '.join(EXPERTS_OVERRIDES)}`: its final "
            "weights, not the checkpoint of its lowest val_mae; the task's other settings), following the "
            "most probable."
            if models.experts is not None
            else ""
        )
        + " *Between the modes*: at its t, the condition's y lies above every demo that passes below the "
        "obstacle and below every demo that passes above it, on no mode's side: the model must pick a mode "
        "the demos do not show there.",
    )
    ctx.table(RANDOM_HEADER, random_rows)
    return RandomConditions(n, drawn, n_gap, stats)


def _mode_gap_section(ctx: Context, models: Models, sides: list[str]) -> dict[str, dict]:
    """The report's section on conditions across the gap between the modes at t = 0 and t = 1 (``sides``:
    each training demo's mode): its text and table; per such t the gap and each model's colliding band."""
    gap_rows, gap_stats = [], {}
    n_scan = QUICK_GAP_POINTS if ctx.quick else GAP_POINTS
    for tc in (0.0, 1.0):
        scan = gap_scan(tc, models.demo_paths, sides, models.t, n_scan)
        if scan is None:  # one mode only there
            continue
        low, high, x, ys = scan
        gap_stats[f"t={tc:g}"] = {"low": low, "high": high, "n": n_scan}
        for model in models.names():
            colliding = [
                float(y) for y in ys if not avoids_obstacle(models.predict(model, tc, np.array([x, y]))[0])
            ]
            gap_stats[f"t={tc:g}"][model] = {
                "colliding": len(colliding),
                "fraction": len(colliding) / n_scan,
                "from": min(colliding, default=None),
                "to": max(colliding, default=None),
            }
            band = f"y {min(colliding):.3f} to {max(colliding):.3f}" if colliding else "none"
            gap_rows.append(
                [f"t={tc:g}", f"{low:.3f} to {high:.3f}", model, pct(len(colliding) / n_scan), band]
            )
    ctx.text(
        "## Across the gap between the modes, at the start and at the end",
        f"{n_scan} conditions evenly spaced in y strictly between the highest demo below the obstacle "
        "and the lowest above it, at t = 0 and at t = 1 (x as the demos have it). A model whose mean moves "
        "continuously with the condition goes from one mode to the other somewhere in this gap, and on the "
        "way its mean crosses the obstacle: the width of that band is what limits the random conditions "
        "between the modes above.",
    )
    ctx.table(["condition at", "gap (y)", "model", "mean collides", "where"], gap_rows)
    return gap_stats


def _compare_with_thesis(
    ctx: Context,
    outcome: dict[tuple[str, str], bool | None],
    valid: RandomConditions,
    at_random: RandomConditions,
    beside: tuple[str, ...],
) -> None:
    """The rows of the table across experiments: Figure 7.2's verdicts and the random conditions', each
    test row after its validation row, of the CNMP and the models ``beside`` it (and the DMP)."""
    end, mid = list(NAMED_CONDITIONS)[2], list(NAMED_CONDITIONS)[1]

    def verdict(model, label):
        v = outcome[(model, label)]
        return "n/a" if v is None else ("avoids" if v else "collides")

    ctx.compare(
        "Fig. 7.2 intermediate / end condition",
        (verdict("CNMP", mid), verdict("CNMP", end)),
        "CNMP avoids / avoids; ProMP fails / fails",
        {m: (verdict(m, mid), verdict(m, end)) for m in (*beside, "DMP")},
    )
    for kind, where in (("valid", valid), ("test", at_random)):
        stats, n = where.stats, where.n
        ctx.compare(
            f"{kind}: avoiding fraction, {n} random conditions between the demos",
            Count(stats["CNMP"]["avoided"], n),
            "not reported" if kind == "test" else "",
            {m: Count(stats[m]["avoided"], n) for m in beside} | {"DMP": "n/a"},
        )
    for kind, where in (("valid", valid), ("test", at_random)):
        ctx.compare(
            f"{kind}: avoiding fraction of those random conditions: among the demos / between the modes",
            where.split("CNMP"),
            "not reported" if kind == "test" else "",
            {m: where.split(m) for m in beside} | {"DMP": "n/a"},
        )


def random_conditions(
    demo_paths: list[np.ndarray], t: np.ndarray, n: int, seed: int
) -> tuple[list[tuple[float, np.ndarray]], int]:
    """``n`` conditions (t, (x, y)): t uniform in [0, 1], y uniform between the lowest and highest of
    ``demo_paths`` (each (len(t), 2)) at t, x the demos' mean x there; those inside the obstacle are drawn
    again. Returns the conditions and the number of draws."""
    rng = np.random.default_rng([seed, 71])
    stacked = np.stack(demo_paths)  # (n_demos, T, 2)
    low, high, x = stacked[:, :, 1].min(0), stacked[:, :, 1].max(0), stacked[:, :, 0].mean(0)
    conditions, drawn = [], 0
    while len(conditions) < n:
        drawn += 1
        tc = float(rng.uniform(0.0, 1.0))
        point = np.array([np.interp(tc, t, x), rng.uniform(np.interp(tc, t, low), np.interp(tc, t, high))])
        if Obstacle2D.clearance(point[None]) > 0:
            conditions.append((tc, point))
    return conditions, drawn


def mode_gap(
    tc: float, demo_paths: list[np.ndarray], sides: list[str], t: np.ndarray
) -> tuple[float, float] | None:
    """The y interval between the two modes at ``tc``: from the highest demo path (each (len(t), 2))
    whose side is "below" to the lowest whose side is "above"; None when one mode is missing or they
    overlap there."""
    at = [np.interp(tc, t, p[:, 1]) for p in demo_paths]
    below = [a for a, s in zip(at, sides, strict=True) if s == "below"]
    above = [a for a, s in zip(at, sides, strict=True) if s == "above"]
    if not below or not above or max(below) >= min(above):
        return None
    return float(max(below)), float(min(above))


def gap_scan(
    tc: float, demo_paths: list[np.ndarray], sides: list[str], t: np.ndarray, n: int = GAP_POINTS
) -> tuple[float, float, float, np.ndarray] | None:
    """``n`` conditions evenly spaced in y strictly inside the gap between the modes at ``tc``:
    (low, high, x, ys (n,)), x the demo paths' (each (len(t), 2)) mean x there; None when
    ``mode_gap`` is."""
    gap = mode_gap(tc, demo_paths, sides, t)
    if gap is None:
        return None
    x = float(np.mean([np.interp(tc, t, d[:, 0]) for d in demo_paths]))
    return gap[0], gap[1], x, np.linspace(gap[0], gap[1], n + 2)[1:-1]


def between_modes(tc: float, y: float, demo_paths: list[np.ndarray], sides: list[str], t: np.ndarray) -> bool:
    """Whether (``tc``, ``y``) lies between the two modes: above every demo path (each (len(t), 2)) whose
    side is "below" and below every one whose side is "above", at ``tc``."""
    gap = mode_gap(tc, demo_paths, sides, t)
    return gap is not None and gap[0] < y < gap[1]
