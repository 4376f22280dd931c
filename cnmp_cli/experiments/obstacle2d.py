"""§7.1: two modes of one skill, obstacle avoidance; the CNMP against ProMP, GMR and DMP."""

from __future__ import annotations

import numpy as np

from cnmp_cli.baselines import PROMP_BASIS, PROMP_SIGMA, DMPBaseline, GMRBaseline, ProMPBaseline
from cnmp_cli.experiments.metrics import avoids_obstacle, distance_to_nearest_demo
from cnmp_cli.experiments.report import Context, experiment, pct, pyplot, quick_steps
from cnmp_cli.experiments.stats import Count
from cnmp_cli.predict import Observation
from cnmp_cli.run import Run
from cnmp_cli.tasks.synthetic import Obstacle2D

GAP_POINTS = 99  # conditions across the gap between the modes, at the start and at the end
QUICK_GAP_POINTS = 19  # with --quick (the DMPs' rollouts make most of the scan's time)


@experiment("obstacle2d", "§7.1", "§7.1 Multiple modes of one skill: obstacle avoidance, CNMP against ProMP")
def _obstacle2d(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record("obstacle2d")
    predictor = ctx.train(demos, quick_steps(ctx, 1500))
    channels = demos.sm_channels
    train_demos = demos.split("train")
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    t = np.linspace(0.0, 1.0, 300)
    demo_paths = [
        np.stack([np.interp(t, p, y[:, k]) for k in range(2)], 1) for p, y in zip(phases, paths, strict=True)
    ]
    promp, dmp, gmr = ProMPBaseline(phases, paths), DMPBaseline(phases, paths), GMRBaseline(phases, paths)

    def predict(model: str, tc: float, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray | None] | None:
        if model == "CNMP":
            p = predictor.predict([Observation(tc, {"x": xy[:1], "y": xy[1:]})], t)
            return p.mean, p.std
        if model == "ProMP":
            return promp.predict([(tc, xy, np.ones(2))], t)
        if model == "GMR":
            return gmr.predict([(tc, xy, np.ones(2))], t), None
        if tc in (0.0, 1.0):  # a DMP is conditioned by its start or goal only
            return dmp.predict(xy if tc == 0 else None, xy if tc == 1 else None, t), None
        return None

    models = ("CNMP", "ProMP", "GMR", "DMP")
    named = {
        "avoiding point (t=0.5, x=0.5, y=0.45)": (0.5, np.array([0.5, 0.45])),
        "intermediate (t=0.2, x=0.2, y=-0.37)": (0.2, np.array([0.2, -0.37])),
        "end (t=1, x=1, y=0.13)": (1.0, np.array([1.0, 0.13])),
    }
    thesis = {"CNMP": ("avoids", "avoids", "avoids"), "ProMP": ("avoids", "fails", "fails")}
    rows, outcome = [], {}
    fig, axes = plt.subplots(len(models), 3, figsize=(12, 3 * len(models)), sharex=True, sharey=True)
    for j, (label, (tc, xy)) in enumerate(named.items()):
        for i, model in enumerate(models):
            ax = axes[i, j]
            Obstacle2D().draw(ax)
            for d in demo_paths:
                ax.plot(d[:, 0], d[:, 1], color="0.7", lw=0.8)
            pred = predict(model, tc, xy)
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
    for model in models:
        verdicts = [outcome[(model, label)] for label in named]
        rows.append(
            [model]
            + ["n/a" if v is None else ("avoids" if v else "**collides**") for v in verdicts]
            + [" / ".join(thesis.get(model, ("-",) * 3))]
        )
    config = predictor.spec.config
    training = ctx.results["training"]["cnmp"]
    trainer = Run(training["run"]).config.get("trainer", {})
    bend, obs = trainer.get("bend_noise", 0.0), trainer.get("obs_noise", 0.0)
    ctx.results["protocol"] = {
        "train_demos": len(train_demos),
        "encoder_layers": config.encoder_layers,
        "query_layers": config.query_layers,
        "hidden": config.hidden,
        "promp_basis": PROMP_BASIS,
        "promp_sigma": PROMP_SIGMA,
        "gmr_components": gmr.n_components,
        "steps": trainer.get("steps"),
        "bend_noise": bend,
        "bend_nearest": bool(trainer.get("bend_nearest")),
        "obs_noise": obs,
        "value_init": config.value_init,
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
        f"{len(train_demos)} training demonstrations (above and below the obstacle, "
        f"`cnmp record obstacle2d`) train the CNMP (encoder {config.encoder_layers} x {config.hidden}, "
        "query network "
        f"{config.query_layers} x {config.hidden}; trained {trainer.get('steps')} steps with bend noise "
        f"{bend:g}{nearest} and observation noise {obs:g}{steep}: {source}), "
        f"a ProMP ({PROMP_BASIS} basis functions, sigma "
        f"{PROMP_SIGMA:g}), a GMR ({gmr.n_components}-component "
        "mixture over whole demos) and DMPs (start/goal conditioning only: the DMP of the demo that "
        "starts, or ends, nearest the condition runs from it, so that it follows the conditioned mode).",
    )
    ctx.text("## The thesis's conditions (Figure 7.2)")
    ctx.table(["model", *named, "thesis (same order)"], rows)
    ctx.figure(
        fig, "figure_7_2.png", "Figure 7.2: the predicted mean (black: avoids, red: collides) and ±1 sd"
    )

    conditions, drawn = random_conditions(demo_paths, t, 20 if ctx.quick else 100, ctx.seed)
    n = len(conditions)
    sides = [d.scene.get("side") for d in train_demos]
    gap = [between_modes(tc, xy[1], demo_paths, sides, t) for tc, xy in conditions]
    n_gap = sum(gap)
    random_rows, stats = [], {}
    for model in ("CNMP", "ProMP", "GMR"):
        means = [predict(model, tc, xy)[0] for tc, xy in conditions]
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
    ctx.text(
        f"## {n} random conditions between the demonstrations",
        "Each is drawn uniformly in t in [0, 1] and, at that t, uniformly in y between the lowest and the "
        "highest training demo (x as the demos have it at t); a draw inside the obstacle, which no path "
        f"through it can avoid, is drawn again ({drawn} draws for {n} conditions). The DMP is left out (it "
        "cannot be conditioned on a via-point). Distance: mean pointwise distance of the predicted mean to "
        "the nearest demonstration. *Between the modes*: at its t, the condition's y lies above every demo "
        "that passes below the obstacle and below every demo that passes above it, on no mode's side: "
        "the model must pick a mode the demos do not show there.",
    )
    ctx.table(
        [
            "model",
            "avoid the obstacle",
            "among the demos",
            "between the modes",
            "distance to nearest demo (median)",
            "(max)",
        ],
        random_rows,
    )
    gap_rows, gap_stats = [], {}
    n_scan = QUICK_GAP_POINTS if ctx.quick else GAP_POINTS
    for tc in (0.0, 1.0):
        scan = gap_scan(tc, demo_paths, sides, t, n_scan)
        if scan is None:  # one mode only there
            continue
        low, high, x, ys = scan
        gap_stats[f"t={tc:g}"] = {"low": low, "high": high, "n": n_scan}
        for model in models:
            colliding = [float(y) for y in ys if not avoids_obstacle(predict(model, tc, np.array([x, y]))[0])]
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
    ctx.results.update(
        {
            "named": {f"{m}: {c}": v for (m, c), v in outcome.items()},
            "random": stats,
            "random_conditions": {"n": n, "drawn": drawn, "seed": ctx.seed, "between_modes": n_gap},
            "mode_gap": gap_stats,
        }
    )
    end, mid = list(named)[2], list(named)[1]

    def verdict(model, label):
        v = outcome[(model, label)]
        return "n/a" if v is None else ("avoids" if v else "collides")

    ctx.compare(
        "Fig. 7.2 intermediate / end condition",
        (verdict("CNMP", mid), verdict("CNMP", end)),
        "CNMP avoids / avoids; ProMP fails / fails",
        {m: (verdict(m, mid), verdict(m, end)) for m in ("ProMP", "GMR", "DMP")},
    )
    ctx.compare(
        f"avoiding fraction, {n} random conditions between the demos",
        Count(stats["CNMP"]["avoided"], n),
        "not reported",
        {m: Count(stats[m]["avoided"], n) for m in ("ProMP", "GMR")} | {"DMP": "n/a"},
    )
    ctx.compare(
        "avoiding fraction of those random conditions: among the demos / between the modes",
        (
            Count(stats["CNMP"]["avoided_among_demos"], n - n_gap),
            Count(stats["CNMP"]["avoided_between_modes"], n_gap),
        ),
        "not reported",
        {
            m: (
                Count(stats[m]["avoided_among_demos"], n - n_gap),
                Count(stats[m]["avoided_between_modes"], n_gap),
            )
            for m in ("ProMP", "GMR")
        }
        | {"DMP": "n/a"},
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
