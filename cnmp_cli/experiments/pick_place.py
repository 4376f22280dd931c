"""§7.4: task parameters; pick and place over a wall, inside and outside the demonstrated settings."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnmp_cli.baselines import (
    ContextualProMPBaseline,
    GMRBaseline,
    LinearFitBaseline,
    ProMPBaseline,
    resample,
)
from cnmp_cli.execute import Episode
from cnmp_cli.experiments.metrics import joint_errors_deg
from cnmp_cli.experiments.report import (
    TEST_SEED,
    Context,
    cnmp_words,
    experiment,
    member_count,
    pyplot,
    quick_steps,
)
from cnmp_cli.experiments.stats import Count, Mean
from cnmp_cli.predict import Ensemble, Observation, Predictor

THESIS_TABLE_7_1 = {  # (h_o, h_w): mean absolute joint errors in degrees, base .. wrist 3
    (3, 3): (0.23, 0.271, 0.173, 0.232, 0.064, 0.254),
    (3, 6): (0.158, 0.167, 0.145, 0.163, 0.061, 0.126),
    (4, 7): (0.099, 0.101, 0.269, 0.280, 0.055, 0.093),
    (7, 9): (0.719, 0.895, 3.569, 3.687, 0.156, 0.665),
    (8, 10): (1.038, 2.325, 8.879, 8.094, 0.360, 0.830),
    (9, 11): (1.861, 5.380, 17.978, 14.894, 0.590, 1.386),
}
JOINTS = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")
INTERPOLATION = ((3, 3), (3, 6), (4, 7))
N_INSIDE = 10  # random test settings inside the training range, beside the thesis's three
MEMBERS = 3  # the CNMP: an ensemble of this many training seeds (docs/sweeps/pick-place-training.md)


def inside_settings(seed: int, n: int, train_params: np.ndarray) -> list[tuple[float, float]]:
    """``n`` settings (h_o, h_w) drawn uniformly inside the training range (the box spanned by the
    training demos' ``train_params`` (J, 2)) from the test stream ``TEST_SEED + seed``, rounded to 0.01."""
    low, high = train_params.min(0), train_params.max(0)
    rng = np.random.default_rng(TEST_SEED + seed)
    return [tuple(float(v) for v in np.round(rng.uniform(low, high), 2)) for _ in range(n)]


BASELINES = ("GMR", "contextual ProMP", "linear fit", "ProMP")  # the Table 7.1 columns beside the CNMP
N_JOINTS = 6  # the SM's first dims: the arm's joint angles
FIGURE_SETTINGS = ((3, 3), (4, 7), (9, 11))  # the rows of Figure 7.9


@dataclass
class Models:
    """The CNMP and the baselines of Table 7.1, fitted to the training demos."""

    cnmp: Predictor | Ensemble
    channels: list  # the demos' SM channels
    gmr: GMRBaseline
    contextual: ContextualProMPBaseline
    linear: LinearFitBaseline
    promp: ProMPBaseline
    grid: np.ndarray  # (100,) the phases the ProMPs are fitted on

    def predictions(self, d) -> dict[str, np.ndarray]:
        """Every model's joint trajectory (N, 6) for ground-truth demo ``d``, conditioned on its gamma and
        start."""
        gamma = np.asarray(d.params, dtype=np.float32)
        phase, sm = d.phase(), d.sm(self.channels)
        start = Observation(0.0, {c.name: d.obs[c.name][0] for c in self.channels})
        start_joints = [(0.0, sm[0, :N_JOINTS], np.ones(N_JOINTS))]
        return {
            "CNMP": self.cnmp.predict([start], phase, params=gamma).channel("joints")[0],
            "GMR": self.gmr.predict([(0.0, sm[0], np.ones(sm.shape[1]))], phase, params=gamma)[:, :N_JOINTS],
            "contextual ProMP": self.contextual.predict(start_joints, phase, gamma)[0],
            "linear fit": self.linear.predict(gamma, phase),
            "ProMP": self.promp.predict(start_joints, phase)[0],
        }


def fit_models(
    predictor: Predictor | Ensemble, channels: list, train_demos: list, params: np.ndarray
) -> Models:
    """The baselines fitted to ``train_demos`` (their settings ``params`` (J, 2)), beside the CNMP
    ``predictor``."""
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    gmr = GMRBaseline(phases, paths, params=params, n_components=1)
    grid = np.linspace(0.0, 1.0, 100)  # the ProMP's EM is cubic in dims x basis: joints only, 30 steps
    promp = ProMPBaseline(
        [grid] * len(paths),
        [resample(p, y[:, :N_JOINTS], grid) for p, y in zip(phases, paths, strict=True)],
        n_iter=30,
    )
    joint_paths = [resample(p, y[:, :N_JOINTS], grid) for p, y in zip(phases, paths, strict=True)]
    contextual = ContextualProMPBaseline([grid] * len(paths), joint_paths, params)
    linear = LinearFitBaseline(phases, [y[:, :N_JOINTS] for y in paths], params)
    return Models(predictor, channels, gmr, contextual, linear, promp, grid)


@experiment(
    "ur10-pick-place",
    "§7.4",
    "§7.4 Task parameters: pick and place over a wall, inside and outside the demos",
)
def _pick_place(ctx: Context) -> None:
    plt = pyplot()
    settings = list(THESIS_TABLE_7_1)
    demos = ctx.record("ur10-pick-place")
    truth = ctx.record(  # the expert's test demos, under /mask/test
        "ur10-pick-place",
        0,
        0,
        task_args={"test_settings": [list(s) for s in settings]},
        file="ground-truth",
        n_test=len(settings),
    )
    predictor = ctx.train_ensemble(demos, quick_steps(ctx, 1500), MEMBERS)
    train_demos = demos.split("train")
    params = np.stack([d.params for d in train_demos])
    models = fit_models(predictor, demos.sm_channels, train_demos, params)
    run_settings = settings[:1] if ctx.quick else settings
    fig, axes = plt.subplots(3, N_JOINTS, figsize=(18, 8))
    errs = _ground_truth_errors(models, truth, settings, train_demos, axes)
    executed = _execute_settings(ctx, predictor, run_settings)
    _write_table_7_1(ctx, models, truth, train_demos, params, errs)
    ctx.figure(
        fig, "figure_7_9.png", "Figure 7.9: (3, 3), (4, 7), (9, 11); gray: the demos, blue: ground truth"
    )
    inside, inside_errs = _inside_training_range(ctx, models, params, list(errs))
    _write_executed(ctx, executed)
    ctx.results["thesis"] = {"table_7_1_deg": {str(s): v for s, v in THESIS_TABLE_7_1.items()}}
    ctx.results["protocol"] = {
        "train_settings": [d.params.tolist() for d in train_demos],
        "test_settings": [list(s) for s in settings],
        "linear_fit_phases": len(models.linear.grid),
        "promp_grid": len(models.grid),
        "inside_settings": [list(x) for x in inside],
        "inside_test_seed": TEST_SEED + ctx.seed,
        "inside_settings_count": len(inside),
        "cnmp_members": member_count(predictor),
    }
    ctx.results["joint_errors_deg"] = {m: {str(s): e for s, e in v.items()} for m, v in errs.items()}
    ctx.results["inside_worst_joint_deg"] = inside_errs
    ctx.results["executed"] = {str(s): o for s, o in executed.items()}
    _compare_with_thesis(ctx, errs, executed)


def _execute_settings(
    ctx: Context, predictor: Predictor | Ensemble, run_settings: list[tuple]
) -> dict[tuple, dict]:
    """Each of ``run_settings`` run in the simulator with ``predictor`` in the closed loop: its outcome."""
    episodes = [Episode(params=np.array(s, dtype=np.float32)) for s in run_settings]
    executed = {}
    for setting, rollout in zip(
        run_settings, ctx.evaluate(predictor, "ur10-pick-place", episodes), strict=True
    ):
        executed[setting] = rollout.outcome
    return executed


def _ground_truth_errors(
    models: Models, truth, settings: list[tuple], train_demos: list, axes
) -> dict[str, dict[tuple, np.ndarray]]:
    """Every model's mean absolute joint errors (6,) in degrees at each test setting, against the expert's
    test demos of ``truth``; plots Figure 7.9's settings into ``axes`` (3, 6)."""
    errs = {"CNMP": {}, "GMR": {}, "contextual ProMP": {}, "linear fit": {}, "ProMP": {}}
    for d, setting in zip(truth.split("test"), settings, strict=True):
        truth_joints = d.obs["joints"]
        predicted = models.predictions(d)
        for name, joints in predicted.items():
            errs[name][setting] = joint_errors_deg(joints, truth_joints)
        if setting in FIGURE_SETTINGS:
            _plot_setting(axes[FIGURE_SETTINGS.index(setting)], setting, d, predicted, train_demos)
    axes[0, 0].legend(fontsize=7)
    axes[0, 0].set_ylabel("degrees")
    return errs


def _plot_setting(row_axes, setting: tuple, d, predicted: dict[str, np.ndarray], train_demos: list) -> None:
    """One row of Figure 7.9, one axis per joint: the training demos in gray, the ground truth ``d`` and
    the CNMP's and the GMR's ``predicted`` joints (N, 6), in degrees."""
    phase = d.phase()
    truth_joints = d.obs["joints"]
    cnmp_joints, gmr_joints = predicted["CNMP"], predicted["GMR"]
    for j in range(N_JOINTS):
        ax = row_axes[j]
        for y in train_demos:
            ax.plot(y.phase(), np.degrees(y.obs["joints"][:, j]), color="0.75", lw=0.7)
        ax.plot(phase, np.degrees(truth_joints[:, j]), "b--", lw=1.2, label="ground truth")
        ax.plot(phase, np.degrees(cnmp_joints[:, j]), "r", lw=1.2, label="CNMP")
        ax.plot(phase, np.degrees(gmr_joints[:, j]), color="tab:green", lw=0.8, label="GMR")
        ax.set_title(f"{setting}: {JOINTS[j]}", fontsize=8)


def _write_table_7_1(
    ctx: Context, models: Models, truth, train_demos: list, params: np.ndarray, errs: dict
) -> None:
    """The report's protocol text and Table 7.1: the CNMP's joint errors and each baseline's worst joint,
    beside the thesis's, at every test setting."""
    settings = list(THESIS_TABLE_7_1)
    ctx.text(
        f"Trained on the thesis's {len(train_demos)} settings h_o x h_w = "
        + ", ".join(f"({o:g}, {w:g})" for o, w in params)
        + " (`cnmp record ur10-pick-place`); "
        f"tested against the scripted expert's trajectories at the {len(settings)} test settings "
        f"(the test set: {len(truth.split('test'))} demos under /mask/test of `data/{truth.path.name}`, "
        "recorded with `--arg test_settings=... --n-test N`), every model conditioned on gamma = (h_o, h_w) "
        "and the start pose. "
        f"CNMP: {cnmp_words(models.cnmp, 'docs/sweeps/pick-place-training.md', ctx.variant)}; "
        "each predicts what the per-phase linear fit of the training demos on [1, gamma] leaves over "
        "(`model.param_trend`, the default with task parameters). Errors are "
        "mean absolute joint errors in degrees over the whole trajectory. GMR: one Gaussian over (gamma, "
        "trajectory), i.e. linear-Gaussian regression from gamma, conditioned on gamma and the start. "
        "Contextual ProMP: a Gaussian over (gamma, ProMP weights of the joints), conditioned on gamma, then "
        f"on the start. Linear fit: the joint angles at each of {len(models.linear.grid)} phases fitted by "
        "least squares on "
        "[1, h_o, h_w] (gamma only), the simplest model that uses gamma. ProMP: the thesis's ProMP, whose "
        "weights do not depend on gamma (conditioned on the start only).",
        "## Table 7.1: average joint errors (degrees)",
    )
    rows = []
    for setting in settings:
        kind = "interpolation" if setting in INTERPOLATION else "extrapolation"
        rows.append(
            [f"{setting} {kind}", "CNMP"]
            + [f"{e:.3f}" for e in errs["CNMP"][setting]]
            + [f"{max(errs[m][setting]):.2f}" for m in BASELINES]
        )
        rows.append(["", "thesis"] + [f"{e:.3f}" for e in THESIS_TABLE_7_1[setting]] + [""] * len(BASELINES))
    ctx.table(["(h_o, h_w)", "", *JOINTS, *(f"{m} worst joint" for m in BASELINES)], rows)


def _inside_training_range(
    ctx: Context, models: Models, params: np.ndarray, names: list[str]
) -> tuple[list[tuple[float, float]], dict[str, list[float]]]:
    """The report's section on random settings inside the training range, with its row of the table
    across experiments: the settings and each of the models ``names``' worst joint error (degrees) at
    each."""
    inside = inside_settings(ctx.seed, 3 if ctx.quick else N_INSIDE, params)
    inside_truth = ctx.record(
        "ur10-pick-place",
        0,
        0,
        task_args={"test_settings": [list(s) for s in inside]},
        file="inside-ground-truth",
        n_test=len(inside),
    )
    inside_errs: dict[str, list[float]] = {m: [] for m in names}
    for d in inside_truth.split("test"):
        for name, joints in models.predictions(d).items():
            inside_errs[name].append(max(joint_errors_deg(joints, d.obs["joints"])))
    ctx.text(
        f"## Inside the training range: {len(inside)} random settings",
        "Settings drawn uniformly in the box spanned by the training settings (the test stream "
        f"{TEST_SEED + ctx.seed}), recorded like the ground truth above (`data/{inside_truth.path.name}`): "
        "each model's worst joint error "
        "(degrees), conditioned on gamma and the start.",
    )
    ctx.table(
        ["(h_o, h_w)", *names],
        [[s, *(f"{inside_errs[m][k]:.2f}" for m in names)] for k, s in enumerate(inside)],
    )

    def spread(model: str) -> tuple[Mean, Mean]:
        """The median and the largest worst-joint error over the random inside settings."""
        values = inside_errs[model]
        return Mean(float(np.median(values)), 2, "°"), Mean(max(values), 2, "°")

    ctx.compare(
        f"worst joint error at {len(inside)} random settings inside the training range, median / max",
        spread("CNMP"),
        "not reported",
        {m: spread(m) for m in BASELINES},
    )
    return inside, inside_errs


def _write_executed(ctx: Context, executed: dict[tuple, dict]) -> None:
    """The report's table of the simulator runs: each executed setting's outcome."""
    ctx.text("## Executed in the simulator (`cnmp execute`)")
    ctx.table(
        ["(h_o, h_w)", "success", "placement error", "upright", "wall touched", "halted", "failure"],
        [
            [
                s,
                o["success"],
                f"{100 * o['placement_error_m']:.1f} cm",
                o["upright"],
                o["touched"],
                f"{o['halt_time_s']:.1f} s",
                o.get("failure", ""),
            ]
            for s, o in executed.items()
        ],
    )


def _compare_with_thesis(ctx: Context, errs: dict, executed: dict[tuple, dict]) -> None:
    """The rows of the table across experiments for Table 7.1's worst joint errors and the executed
    successes."""
    settings = list(THESIS_TABLE_7_1)

    def worst(model: str) -> tuple[Mean, Mean]:
        """The worst joint error in interpolation / in extrapolation."""
        inside = max(max(errs[model][s]) for s in INTERPOLATION)
        outside = max(max(errs[model][s]) for s in settings if s not in INTERPOLATION)
        return Mean(inside, 2, "°"), Mean(outside, 1, "°")

    ctx.compare(
        "Table 7.1 worst joint error, interpolation / extrapolation",
        worst("CNMP"),
        "0.28° / 18.0°",
        {m: worst(m) for m in BASELINES},
    )
    wins = sum(o["success"] for o in executed.values())
    ctx.compare(
        "executed successes at the test settings",
        Count(wins, len(executed)),
        "4/6 (every setting up to (7, 9))",
    )
