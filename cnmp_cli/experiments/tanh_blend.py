"""§7.6: blending primitives; the plain CNMP against the locally weighted CNMP."""

from __future__ import annotations

import math

import numpy as np

from cnmp_cli.baselines import ProMPBaseline
from cnmp_cli.experiments.metrics import (
    CONDITION_TOLERANCE,
    SWITCH_TOLERANCE,
    SWITCH_WINDOW,
    switches_primitives,
)
from cnmp_cli.experiments.report import Context, experiment, pyplot, quick_steps
from cnmp_cli.experiments.stats import Mean
from cnmp_cli.predict import Observation, Predictor

SIGMAS_LW = (0.02, 0.05, 0.1, 0.2, 0.5, math.inf)


@experiment(
    "tanh-blend",
    "§7.6",
    "§7.6 Blending primitives: CNMP against the locally weighted CNMP",
    primary="lw-cnmp",
)
def _tanh_blend(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record("tanh-blend")
    plain = ctx.train(demos, ["model.sigma_lw=null", *quick_steps(ctx, 1000)], label="cnmp")
    local = ctx.train(demos, quick_steps(ctx, 1000), label="lw-cnmp")
    conds = [Observation(0.0, {"y": np.array([1.0])}), Observation(1.0, {"y": np.array([1.0])})]
    t = np.linspace(0.0, 1.0, 200)
    train_demos = demos.split("train")
    steepness = float(train_demos[0].scene["k"])  # the recording's k in y = tanh(k(2t - 1))
    means = _conditioned_means(plain, local, train_demos, demos.sm_channels, conds, t)
    primitives = [np.interp(t, d.phase(), d.obs["y"][:, 0]) for d in train_demos]
    verdicts = {m: switches_primitives(y, t, primitives, [(0.0, 1.0), (1.0, 1.0)]) for m, y in means.items()}
    sweep = {s: local.predict(conds, t, sigma_lw=s).mean[:, 0] for s in SIGMAS_LW}
    fig = _blend_figure(plt, train_demos, t, means, sweep)
    _write_tables(ctx, steepness, means, verdicts, sweep)
    ctx.figure(fig, "figure_7_15.png", "Figure 7.15: CNMP against LW-CNMP (left), sigma_lw (right)")
    _write_results(ctx, steepness, means, verdicts, sweep)
    _compare_with_thesis(ctx, means, verdicts)


def condition_errors(y: np.ndarray) -> tuple[float, float]:
    """|y - 1| at the first and at the last of a predicted mean ``y`` (T,): the errors at the two
    conditions (t=0, y=1) and (t=1, y=1)."""
    return abs(float(y[0]) - 1.0), abs(float(y[-1]) - 1.0)


def _conditioned_means(
    plain: Predictor,
    local: Predictor,
    train_demos: list,
    channels: list,
    conds: list[Observation],
    t: np.ndarray,
) -> dict[str, np.ndarray]:
    """Each model's predicted mean y (len(t),) given both ``conds``: the plain CNMP, the LW-CNMP (named with
    its sigma_lw) and a ProMP of the ``train_demos``."""
    sigma = local.spec.config.sigma_lw
    promp = ProMPBaseline([d.phase() for d in train_demos], [d.sm(channels) for d in train_demos])
    return {
        "CNMP": plain.predict(conds, t).mean[:, 0],
        f"LW-CNMP (sigma_lw {sigma})": local.predict(conds, t).mean[:, 0],
        "ProMP": promp.predict([(c.t, c.values["y"], np.ones(1)) for c in conds], t)[0][:, 0],
    }


def _blend_figure(plt, train_demos: list, t: np.ndarray, means: dict, sweep: dict):
    """Figure 7.15: the models' means (left) and the LW-CNMP's at each query-time sigma_lw (right), each
    (len(t),) over the demos in gray."""
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    for d in train_demos:
        ax.plot(d.phase(), d.obs["y"][:, 0], color="0.7", lw=1)
        ax2.plot(d.phase(), d.obs["y"][:, 0], color="0.7", lw=1)
    for m, y in means.items():
        ax.plot(t, y, label=m)
    ax.plot([0, 1], [1, 1], "ko")
    ax.set_title("conditioned on (t=0, y=1) and (t=1, y=1)")
    ax.legend(fontsize=8)
    for s, y in sweep.items():
        ax2.plot(t, y, label=f"sigma_lw {s:g}")
    ax2.plot([0, 1], [1, 1], "ko")
    ax2.set_title("the LW-CNMP's sigma_lw at query time")
    ax2.legend(fontsize=8)
    return fig


def _switching_rows(means: dict[str, np.ndarray], verdicts: dict[str, dict]) -> list[list[str]]:
    """One row per model: its errors at the two conditions, the demo it follows near each end (with the
    largest deviation) and whether it switches."""
    return [
        [
            m,
            f"{condition_errors(y)[0]:.3f}",
            f"{condition_errors(y)[1]:.3f}",
            f"demo {verdicts[m]['start_primitive']}, {verdicts[m]['start_deviation']:.3f}",
            f"demo {verdicts[m]['end_primitive']}, {verdicts[m]['end_deviation']:.3f}",
            "yes" if verdicts[m]["switches"] else "**no**",
        ]
        for m, y in means.items()
    ]


def _write_tables(ctx: Context, steepness: float, means: dict, verdicts: dict, sweep: dict) -> None:
    """The report's text and its two tables: errors and switching per model, and the sigma_lw sweep."""
    rows = _switching_rows(means, verdicts)
    ctx.text(
        f"Two demos, y = tanh({steepness:g}(2t - 1)) and y = -tanh({steepness:g}(2t - 1)) (`cnmp record "
        "tanh-blend`); no demo passes "
        "through both (t=0, y=1) and (t=1, y=1). The plain CNMP averages the two representations; the "
        "locally weighted CNMP weights each by a Gaussian in time around the query (width sigma_lw) and so "
        "can switch from one primitive to the other. Errors: |predicted mean - 1| at t = 0 and t = 1. "
        "Switching (the thesis's claim, §7.6): the mean meets both conditions within "
        f"{CONDITION_TOLERANCE:g}, follows one demo for t <= {SWITCH_WINDOW:g} and the other for "
        f"t >= {1 - SWITCH_WINDOW:g}, each within {SWITCH_TOLERANCE:g} (largest deviation in the window); "
        "every model is scored by this rule.",
        "## Error at the two conditions and switching (Figure 7.15)",
    )
    ctx.table(
        [
            "model",
            "error at t=0",
            "error at t=1",
            f"followed for t <= {SWITCH_WINDOW:g} (largest deviation)",
            f"followed for t >= {1 - SWITCH_WINDOW:g}",
            "switches",
        ],
        rows,
    )
    ctx.text("## The effect of sigma_lw (the same LW-CNMP, width changed at query time)")
    ctx.table(
        ["sigma_lw", "error at t=0", "error at t=1", "y at t=0.5"],
        [
            [
                f"{s:g}",
                f"{condition_errors(y)[0]:.3f}",
                f"{condition_errors(y)[1]:.3f}",
                f"{y[len(y) // 2]:+.3f}",
            ]
            for s, y in sweep.items()
        ],
    )


def _write_results(ctx: Context, steepness: float, means: dict, verdicts: dict, sweep: dict) -> None:
    """results.json's errors, switching verdicts, protocol and sigma_lw sweep."""
    ctx.results["errors"] = {m: condition_errors(y) for m, y in means.items()}
    ctx.results["switching"] = verdicts
    ctx.results["protocol"] = {
        "steepness": steepness,
        "switch_window": SWITCH_WINDOW,
        "switch_window_end": 1 - SWITCH_WINDOW,
        "switch_tolerance": SWITCH_TOLERANCE,
        "condition_tolerance": CONDITION_TOLERANCE,
    }
    ctx.results["sigma_lw"] = {
        f"{s:g}": {"errors": condition_errors(y), "y_mid": float(y[len(y) // 2])} for s, y in sweep.items()
    }


def _compare_with_thesis(ctx: Context, means: dict, verdicts: dict) -> None:
    """The two rows of the table across experiments: switching, and the worst error at the conditions."""
    worst = {m: max(condition_errors(y)) for m, y in means.items()}
    lw_name = next(m for m in means if m.startswith("LW"))
    ctx.compare(
        "switches from one primitive to the other while meeting both conditions (§7.6 rule)",
        "yes" if verdicts[lw_name]["switches"] else "no",
        "LW-CNMP switches, CNMP does not (Figure 7.15)",
        {m: "yes" if verdicts[m]["switches"] else "no" for m in ("ProMP",)}
        | {"plain CNMP": "yes" if verdicts["CNMP"]["switches"] else "no"},
    )
    ctx.compare(
        "worst error at the two conditions, LW-CNMP",
        Mean(worst[lw_name]),
        "LW-CNMP meets both, CNMP does not (figure only)",
        {"plain CNMP": Mean(worst["CNMP"]), "ProMP": Mean(worst["ProMP"])},
    )
