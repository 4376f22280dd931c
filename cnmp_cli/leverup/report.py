"""The chapter-3 report (Figures 3.7-3.13): the learning curves, the type matrices, the learning space,
written as report.md, results.json and three PNGs."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from cnmp_cli.leverup.dataset import load_lever_up, recorded_lift
from cnmp_cli.leverup.evaluation import learning_curve, type_matrix
from cnmp_cli.leverup.learners import DECODE, MIRROR, MLP, QUICK_MLP, SCALING, SVM_C, SVM_MAX_ROWS, features
from cnmp_cli.leverup.shapes import Shape

THESIS = {
    "ForcePose": "76 % (shape level)",
    "ShapeCon": "about 35 points above ForcePose; 72 % at 10 % of the data rising to 90 % at 90 %",
}
FEATURES = ("ForcePose", "ShapeCon")
LEARNERS = ("MLP", "SVM")


def write_report(
    data: str | Path, out: str | Path, quick: bool = False, seed: int = 0, split_seed: int | None = None
) -> Path:
    """The chapter-3 report: learning curves, the train-on-one-type matrices, the learning-space scatter;
    the learners drawn from ``seed``, the training and test shapes from ``split_seed`` (default ``seed``)."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    from sklearn.exceptions import ConvergenceWarning

    shapes = load_lever_up(data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fractions = [0.1, 0.5, 0.9] if quick else [0.1, 0.3, 0.5, 0.7, 0.9]
    mlp = MLP | (QUICK_MLP if quick else {})
    with warnings.catch_warnings():  # the MLP runs its fixed epochs; that it could go on is expected
        warnings.simplefilter("ignore", ConvergenceWarning)
        curve = learning_curve(shapes, fractions, seed, split_seed, mlp)
        matrices = type_matrix(shapes, "MLP", seed, split_seed, mlp)
    _plot_learning_curve(curve, out / "learning_curve.png")
    _plot_type_matrices(matrices, out / "type_matrix.png")
    _plot_learning_space(shapes, out / "learning_space.png")
    seconds = time.perf_counter() - t0
    lines = [
        "# Lever-up support prediction with shape contexts (thesis chapter 3)",
        "",
        _protocol(shapes, os.path.relpath(data, out), seconds, quick, mlp),
        "",
        *_curve_section(curve, fractions),
        *_matrix_section(matrices),
        "## The learning space (Figures 3.7-3.9)",
        "",
        "![learning space](learning_space.png)",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    results = _results(curve, matrices, shapes, seconds, seed, split_seed, fractions, mlp, data)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    return path


def _plot_learning_curve(curve: list[dict], path: Path) -> None:
    """Figures 3.10, 3.11: shape-level accuracy against the training fraction, one panel per learner."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, learner in zip(axes, LEARNERS, strict=True):
        for feats in FEATURES:
            pts = [
                (r["fraction"], r["shape_acc"])
                for r in curve
                if r["learner"] == learner and r["features"] == feats
            ]
            ax.plot(*zip(*pts, strict=True), "o-", label=feats)
        ax.set_title(f"{learner}: shape-level accuracy on held-out shapes")
        ax.set_xlabel("fraction of shapes used for training")
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("accuracy")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_type_matrices(matrices: dict, path: Path) -> None:
    """Figures 3.12, 3.13: the train-on-one-type matrices (T, T) of each feature set."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, feats in zip(axes, FEATURES, strict=True):
        types, matrix = matrices[feats]
        im = ax.imshow(matrix, vmin=0, vmax=1, cmap="viridis")
        ax.set_xticks(range(len(types)), types)
        ax.set_yticks(range(len(types)), types)
        ax.set_xlabel("corners of the test shapes")
        ax.set_ylabel("corners of the training shapes")
        ax.set_title(f"MLP, {feats}")
        for i in range(len(types)):
            for j in range(len(types)):
                ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_learning_space(shapes: list[Shape], path: Path) -> None:
    """Figures 3.7-3.9: the force points in the corner frame, coloured by label."""
    import matplotlib.pyplot as plt

    x, y, _ = features(shapes, False)
    fig, ax = plt.subplots(figsize=(5, 5))
    for label, color in ((0, "tab:gray"), (1, "tab:red")):
        sel = y == label
        ax.scatter(x[sel, 0], x[sel, 1], s=3, c=color, alpha=0.4, label=["not support", "support"][label])
    ax.set_xlabel("force point x in the corner frame (shape scale)")
    ax.set_ylabel("force point y (towards the previous corner)")
    ax.legend(markerscale=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _data_facts(shapes: list[Shape]) -> tuple[int, int, float]:
    """(lever-ups, corner labels, support rate) of ``shapes``."""
    n_cases = sum(len(s.force_points) for s in shapes)
    n_labels = int(sum(s.labels.size for s in shapes))
    return n_cases, n_labels, float(np.mean(np.concatenate([s.labels.ravel() for s in shapes])))


def _protocol(shapes: list[Shape], data: str, seconds: float, quick: bool, mlp: dict) -> str:
    """The report's first paragraph: the data, the run time and how the learners are set up."""
    n_cases, n_labels, rate = _data_facts(shapes)
    return (
        f"Data: `{data}` (from this report's folder), {len(shapes)} shapes, "
        f"{n_cases} lever-ups, "
        f"{n_labels} corner labels; support rate "
        f"{rate:.2f}. "
        f"Run time {seconds:.0f} s"
        + (" (--quick)." if quick else ".")
        + f" The MLP trains at most {mlp['max_iter']} epochs (Adam)"
        + (", stopped early on a tenth of its training rows" if mlp.get("early_stopping") else "")
        + f"; the SVM (RBF, C = {SVM_C:g}) on at most "
        f"{SVM_MAX_ROWS} corner rows"
        " (a seeded subsample). Inputs: "
        + (
            "the force pose standardized per column, the shape context as one block (one mean, one std)."
            if SCALING == "block"
            else "every column standardized."
        )
        + (
            " The learners train on the training shapes and their mirror images, and a corner's score is"
            " the mean of its scores in the shape and in its mirror image (`MIRROR`)."
            if MIRROR
            else ""
        )
        + (
            " A case's supports are the two corners of the edge whose corner scores sum highest (`DECODE`:"
            " a lever-up rests on an edge); the thesis decides each corner on its own, and the table gives"
            " that decision's accuracy too, from the same learners."
            if DECODE == "edge"
            else ""
        )
        + " Shapes are split into training and test shapes at random (seeded)."
    )


def _curve_section(curve: list[dict], fractions: list[float]) -> list[str]:
    """The learning-curve table: one row per training fraction, shape-level accuracy per learner."""
    lines = [
        "## Learning curve (Figures 3.10, 3.11): shape-level accuracy on held-out shapes",
        "",
        "A case counts as right only when every corner of the shape is classified right."
        + (" In brackets: each corner decided on its own (the thesis's)." if DECODE == "edge" else ""),
        "",
        "| fraction | train / test shapes | MLP ForcePose | MLP ShapeCon | SVM ForcePose | SVM ShapeCon |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for frac in fractions:
        cell = {(r["learner"], r["features"]): r for r in curve if r["fraction"] == frac}
        any_row = next(iter(cell.values()))
        lines.append(
            f"| {frac:.0%} | {any_row['n_train']} / {any_row['n_test']} | "
            + " | ".join(
                f"{cell[(lr, ft)]['shape_acc']:.1%}"
                + (f" ({cell[(lr, ft)]['shape_acc_per_corner']:.1%})" if DECODE == "edge" else "")
                for lr in LEARNERS
                for ft in FEATURES
            )
            + " |"
        )
    return lines + [
        "",
        f"Thesis: ForcePose {THESIS['ForcePose']}; ShapeCon {THESIS['ShapeCon']}.",
        "",
        "![learning curve](learning_curve.png)",
        "",
    ]


def _matrix_section(matrices: dict) -> list[str]:
    """The train-on-one-type tables, one per feature set."""
    lines = [
        "## Train on one polygon type, test on each (Figures 3.12, 3.13), MLP, shape-level accuracy",
        "",
        "Each type's shapes are split in two at random (seeded); the MLP trains on one half of a type and is "
        "tested on the remaining polygons: the other half of the same type (the diagonal) and every shape "
        "of each other type.",
        "",
    ]
    for feats in FEATURES:
        types, matrix = matrices[feats]
        lines += [
            f"**{feats}** (rows: corners of the training shapes, columns: of the test shapes)",
            "",
            "| train \\ test | " + " | ".join(map(str, types)) + " |",
            "| --- |" + " --- |" * len(types),
        ]
        for i, k in enumerate(types):
            lines.append(
                f"| {k} | " + " | ".join("n/a" if np.isnan(v) else f"{v:.2f}" for v in matrix[i]) + " |"
            )
        lines.append("")
    return lines + ["![type matrix](type_matrix.png)", ""]


def _results(curve, matrices, shapes, seconds, seed, split_seed, fractions, mlp, data) -> dict:
    """results.json: every figure of the report with the protocol that produced it."""
    n_cases, n_labels, rate = _data_facts(shapes)
    return {
        "learning_curve": curve,
        "type_matrix": {
            k: {"types": v[0], "matrix": [[None if np.isnan(x) else x for x in row] for row in v[1]]}
            for k, v in matrices.items()
        },
        "seed": seed,
        "split_seed": seed if split_seed is None else split_seed,
        "data": {
            "shapes": len(shapes),
            "lever_ups": n_cases,
            "corner_labels": n_labels,
            "support_rate": rate,
            "seconds": seconds,
        },
        "protocol": {
            "fractions": fractions,
            "mlp_epochs": mlp["max_iter"],
            "mlp": {k: list(v) if isinstance(v, tuple) else v for k, v in mlp.items()},
            "svm_c": SVM_C,
            "svm_max_rows": SVM_MAX_ROWS,
            "scaling": SCALING,
            "mirror": MIRROR,
            "decode": DECODE,
            "lift": recorded_lift(data),
        },
        "thesis": THESIS,
    }
