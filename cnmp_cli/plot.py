"""Every figure, in one style: the thesis's Figures 7.2/7.9 (demos in gray, conditions as black dots,
the predicted mean with a +-2 sigma band)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cnmp_cli.data.format import Channel, Demo  # noqa: E402
from cnmp_cli.outputs import PLOT  # noqa: E402
from cnmp_cli.predict import Observation, Prediction  # noqa: E402
from cnmp_cli.tasks import Task  # noqa: E402

DEMO_STYLE = {"color": "0.6", "lw": 0.8, "alpha": 0.8}
TRUTH_STYLE = {"color": "tab:blue", "lw": 1.2, "ls": "--"}
COLORS = ["black", "tab:red", "tab:green", "tab:purple"]


def _save(fig, path: str | Path) -> Path:
    """Lay out, write as PNG (creating the folder) and close."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, metadata={"Software": PLOT})  # the marker that tells our plots apart
    plt.close(fig)
    return path


def _dims(channels: list[Channel]) -> list[tuple[str, str, int]]:
    """(label, channel, index) per SM dim."""
    return [(c.name if c.dim == 1 else f"{c.name}[{i}]", c.name, i) for c in channels for i in range(c.dim)]


def plot_predictions(
    path: str | Path,
    predictions: list[Prediction],
    conditions: list[list[Observation]],
    demos: list[Demo],
    task: Task | None = None,
    truth: Demo | None = None,
    labels: list[str] | None = None,
    title: str = "",
    weights: list[float] | None = None,
) -> Path:
    """One panel per SM dim against phase, plus an x-y panel when the SM is two 1-D channels.

    ``conditions[k]`` are the condition points of ``predictions[k]``; ``demos`` are drawn in gray;
    ``weights[k]`` in [0, 1] (an expert's probability) sets its line's width and its band's opacity.
    """
    weights = weights or [1.0] * len(predictions)
    channels = predictions[0].channels
    dims = _dims(channels)
    xy = len(dims) == 2 and all(c.dim == 1 for c in channels)
    n_panels = len(dims) + xy
    cols = min(n_panels, 3)
    rows = int(np.ceil(n_panels / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    flat = axes.ravel()
    for k, (label, name, i) in enumerate(dims):
        ax = flat[k]
        for d in demos:
            ax.plot(d.phase(), d.obs[name][:, i], **DEMO_STYLE)
        if truth is not None:
            ax.plot(truth.phase(), truth.obs[name][:, i], **TRUTH_STYLE, label="ground truth")
        for p, (pred, conds) in enumerate(zip(predictions, conditions, strict=True)):
            mean, std = pred.channel(name)
            color = COLORS[p % len(COLORS)]
            w = weights[p]
            ax.fill_between(
                pred.t, mean[:, i] - 2 * std[:, i], mean[:, i] + 2 * std[:, i], color=color, alpha=0.15 * w
            )
            ax.plot(pred.t, mean[:, i], color=color, lw=0.5 + w, label=labels[p] if labels else None)
            for obs in conds:
                if name in obs.values:
                    ax.plot(obs.t, obs.values[name][i], "o", color=color, ms=6, mec="white")
        ax.set_xlabel("t (phase)")
        ax.set_ylabel(label)
        ax.set_xlim(0, 1)
    if xy:
        ax = flat[len(dims)]
        (xn, _, _), (yn, _, _) = dims
        if task is not None:
            task.draw(ax, truth.scene if truth is not None else None)
        for d in demos:
            ax.plot(d.obs[xn][:, 0], d.obs[yn][:, 0], **DEMO_STYLE)
        if truth is not None:
            ax.plot(truth.obs[xn][:, 0], truth.obs[yn][:, 0], **TRUTH_STYLE)
        for p, (pred, conds) in enumerate(zip(predictions, conditions, strict=True)):
            color = COLORS[p % len(COLORS)]
            mx, (my, sy) = pred.channel(xn)[0], pred.channel(yn)
            ax.fill_between(
                mx[:, 0],
                my[:, 0] - 2 * sy[:, 0],
                my[:, 0] + 2 * sy[:, 0],
                color=color,
                alpha=0.15 * weights[p],
            )
            ax.plot(mx[:, 0], my[:, 0], color=color, lw=0.5 + weights[p])
            for obs in conds:
                if xn in obs.values and yn in obs.values:
                    ax.plot(obs.values[xn][0], obs.values[yn][0], "o", color=color, ms=6, mec="white")
        ax.set_xlabel(xn)
        ax.set_ylabel(yn)
        ax.set_aspect("equal", adjustable="datalim")
    for ax in flat[n_panels:]:
        ax.set_visible(False)
    if labels:
        flat[0].legend(fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_comparison(path: str | Path, shown: list, train: list[Demo], channels: list[Channel]) -> Path:
    """``cnmp compare``'s overlay: for each shown demo (a column), every model's prediction over the training
    demos (gray), the demo itself (dashed) and its observed points (black dots); a row per SM dim, and
    an x-y row when the SM is two 1-D channels. ``shown``: (demo, observations, {model: mean (N, D)})."""
    dims = _dims(channels)
    xy = len(dims) == 2 and all(c.dim == 1 for c in channels)
    rows, cols = min(len(dims), 6) + xy, len(shown)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    models = list(shown[0][2])
    colors = {m: ("black" if k == 0 else plt.get_cmap("tab10")(k - 1)) for k, m in enumerate(models)}
    for col, (demo, observations, means) in enumerate(shown):
        truth = demo.sm(channels)
        offsets = np.cumsum([0] + [c.dim for c in channels])
        index = {c.name: offsets[j] for j, c in enumerate(channels)}
        for row, (label, name, i) in enumerate(dims[: rows - xy]):
            ax, k = axes[row, col], index[name] + i
            for d in train:
                ax.plot(d.phase(), d.obs[name][:, i], **DEMO_STYLE)
            ax.plot(demo.phase(), truth[:, k], **TRUTH_STYLE, label=demo.name)
            for m, mean in means.items():
                ax.plot(demo.phase(), mean[:, k], color=colors[m], lw=1.6 if m == models[0] else 1.0, label=m)
            for o in observations:
                ax.plot(o.t, o.values[name][i], "o", color="black", ms=6, mec="white")
            ax.set_xlabel("t (phase)")
            ax.set_ylabel(label)
        axes[0, col].set_title(demo.name, fontsize=9)
        if xy:
            ax = axes[rows - 1, col]
            (xn, _, _), (yn, _, _) = dims
            for d in train:
                ax.plot(d.obs[xn][:, 0], d.obs[yn][:, 0], **DEMO_STYLE)
            ax.plot(truth[:, 0], truth[:, 1], **TRUTH_STYLE)
            for m, mean in means.items():
                ax.plot(mean[:, 0], mean[:, 1], color=colors[m], lw=1.6 if m == models[0] else 1.0)
            for o in observations:
                ax.plot(o.values[xn][0], o.values[yn][0], "o", color="black", ms=6, mec="white")
            ax.set_xlabel(xn)
            ax.set_ylabel(yn)
            ax.set_aspect("equal", adjustable="datalim")
    axes[0, 0].legend(fontsize=7, loc="best")
    return _save(fig, path)


def validation_figure(t: np.ndarray, truth: np.ndarray, mean: np.ndarray, std: np.ndarray, labels: list[str]):
    """A validation demo against its prediction (from its first point): t (L,), truth, mean, std (L, D);
    the first 6 dims. Returns the figure (the caller logs and closes it)."""
    n = min(len(labels), 6)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 2.6), squeeze=False)
    for k, ax in enumerate(axes[0]):
        ax.plot(t, truth[:, k], **TRUTH_STYLE, label="validation demo")
        ax.fill_between(t, mean[:, k] - 2 * std[:, k], mean[:, k] + 2 * std[:, k], color="black", alpha=0.15)
        ax.plot(t, mean[:, k], color="black", lw=1.2, label="predicted")
        ax.set_title(labels[k], fontsize=9)
        ax.set_xlabel("t (phase)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_rollout(path: str | Path, rollout) -> Path:
    """Executed (measured) vs predicted SM per dim over the ticks, sigma bands, halts shaded, perturbations
    marked (dotted red), switches to another expert (dashed purple); with a panel of the predicted final
    (x, y) over time where the SM has a ``tcp`` channel."""
    dims = _dims(rollout.channels)
    final_xy = any(c.name == "tcp" for c in rollout.channels)
    n_panels = len(dims) + final_xy
    cols = min(n_panels, 4)
    rows = int(np.ceil(n_panels / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.8 * rows), squeeze=False)
    flat = axes.ravel()
    from cnmp_cli.sim.expert import CONTROL_HZ

    seconds = np.arange(len(rollout.phase)) / CONTROL_HZ
    halted = rollout.halted
    for k, (label, _, _) in enumerate(dims):
        ax = flat[k]
        mean, std = rollout.predicted[:, k], rollout.predicted_std[:, k]
        ax.fill_between(seconds, mean - 2 * std, mean + 2 * std, color="black", alpha=0.15, lw=0)
        ax.plot(seconds, mean, color="black", lw=1.2, label="predicted")
        ax.plot(seconds, rollout.measured[:, k], **TRUTH_STYLE, label="executed")
        if halted.any():
            ax.fill_between(
                seconds,
                0,
                1,
                where=halted,
                transform=ax.get_xaxis_transform(),
                color="tab:orange",
                alpha=0.2,
                lw=0,
            )
        for switch in np.flatnonzero(np.diff(rollout.expert)) + 1:  # the loop followed another expert
            ax.axvline(seconds[switch], color="tab:purple", lw=1, ls="--")
        for pert in rollout.perturbations:
            if pert.applied_at_tick is not None:
                ax.axvline(
                    seconds[min(pert.applied_at_tick, len(seconds) - 1)], color="tab:red", lw=1, ls=":"
                )
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("s")
    if final_xy:
        ax = flat[len(dims)]
        start = next(i for i, (_, name, _) in enumerate(dims) if name == "tcp")
        xy = rollout.predicted_final[:, start : start + 2]
        scatter = ax.scatter(xy[:, 0], xy[:, 1], c=seconds, cmap="viridis", s=8)
        ax.plot(rollout.measured[-1, start], rollout.measured[-1, start + 1], "k*", ms=10)
        ax.set_title("predicted final x-y (colour: time)", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        fig.colorbar(scatter, ax=ax, fraction=0.046)
    for ax in flat[n_panels:]:
        ax.set_visible(False)
    flat[0].legend(fontsize=7)
    outcome = rollout.outcome
    fig.suptitle(
        f"{rollout.task}: success={outcome['success']}  placement error "
        f"{outcome['placement_error_m'] * 100:.1f} cm  halted {outcome['halt_time_s']:.1f} s  "
        + "  ".join(str(p) for p in rollout.perturbations),
        fontsize=10,
    )
    return _save(fig, path)
