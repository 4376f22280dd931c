"""``cnmp bench training``: batched training against the original scheme, one step with the fused Adam,
and the time to a validation error against the number of demos."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cnmp_cli.bench.figure import Figure, timed
from cnmp_cli.model.cnmp import CNMP
from cnmp_cli.model.losses import gaussian_nll


# --- training --------------------------------------------------------------------------------------------
def naive_training(data, valid, spec, steps: int, lr: float = 1e-4, seed: int = 0, val_every: int = 0):
    """The original scheme: each step one demo, n in [1, n_max] observations, one target, Adam ``lr``.
    Returns (model, seconds, [(step, elapsed_s, val_mae)])."""
    from cnmp_cli.train import validation_mae

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = CNMP(spec.config)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, fused=True)  # the trainer's Adam
    curve = []
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        batch = data.sample(gen, 1, 5, 1, 0.0)
        mu, sigma = model(batch)
        loss = gaussian_nll(mu, sigma, batch.target_y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if (val_every and step % val_every == 0) or step == steps:
            curve.append((step, time.perf_counter() - t0, validation_mae(model, valid, spec)))
            model.train()
    return model, time.perf_counter() - t0, curve


def _recorded(root: Path, n_demos: int | None = None, task: str = "obstacle2d"):
    """A freshly recorded set of ``task`` (its default size, or ``n_demos`` with a tenth valid)."""
    from cnmp_cli.data.format import load_demos
    from cnmp_cli.record import record

    kwargs = {"n_demos": n_demos, "n_valid": max(2, (n_demos or 10) // 10)} if n_demos else {}
    return load_demos(record(task, root / f"{task}-{n_demos}.h5", seed=0, **kwargs).path)


WITHOUT_NOISE = ["trainer.obs_noise=0", "trainer.bend_noise=0", "model.value_init=0"]  # a task config may set


def _batched_training(dataset: Path, task: str, root: Path, steps: int, extra: list[str] = ()):
    """The default trainer on ``dataset``, without observation or bend noise or steep value units (the
    original scheme has none; a task config may set them); returns [(step, elapsed_s, val_mae)] from its
    metrics."""
    from cnmp_cli.run import Run

    return [
        (int(r["step"]), r["elapsed_s"], r["val_mae"])
        for r in Run(_train_run(dataset, task, root, steps, [*WITHOUT_NOISE, *extra])).metrics()
    ]


def _train_run(dataset: Path, task: str, root: Path, steps: int, extra: list[str] = ()) -> Path:
    """The default trainer on ``dataset`` for ``steps``, validating every 100: its run folder."""
    from cnmp_cli.config import compose_config
    from cnmp_cli.train import train

    overrides = [
        f"task={task}",
        f"task.dataset={dataset}",
        f"run_dir={root / 'runs'}",
        f"trainer.steps={steps}",
        f"trainer.val_every={VAL_EVERY}",
        "trainer.checkpoint_every=100000",
        *extra,
    ]
    cfg, raw = compose_config(overrides)
    return train(cfg, raw, overrides).run_dir


VAL_EVERY = 100  # both training schemes validate every this many steps


def _time_to(curve, target: float) -> float | None:
    return next((elapsed for _, elapsed, val in curve if val <= target), None)


def _step_figure(data, spec, trainer, repeats: int, inner: int) -> Figure:
    """One step of the default trainer (its sampling, forward, backward, update; without its learning-rate
    schedule) with its fused Adam, against the same step with PyTorch's per-tensor Adam."""
    from cnmp_cli.train import make_optimizer, optimization_step, training_batch

    def step_with(fused: bool) -> Callable[[], object]:
        torch.manual_seed(0)
        model, gen = CNMP(spec.config), torch.Generator().manual_seed(0)
        optimizer = make_optimizer(model, trainer, fused)
        return lambda: optimization_step(model, optimizer, training_batch(data, gen, trainer), trainer)

    steps = {True: step_with(True), False: step_with(False)}
    times: dict[bool, list[float]] = {True: [], False: []}
    for r in range(repeats):  # interleaved, each first in turn, so that a slow spell hits both alike
        for fused in (True, False) if r % 2 == 0 else (False, True):
            times[fused] += timed(steps[fused], 1, inner)
    return Figure(
        f"training step of the default model (batch {trainer.batch_size}, {trainer.n_targets} targets)",
        "s",
        times[True],
        "per-tensor Adam",
        times[False],
        note=f"the trainer's fused Adam; {inner} steps per repeat, the two interleaved",
    )


def bench_training(repeats: int = 3, quick: bool = False) -> tuple[list[Figure], dict]:
    """Batched vs the original scheme, a training step with the fused Adam vs the per-tensor one, and time
    to a fixed validation error against the demo count."""
    from cnmp_cli.batching import DemoTensors
    from cnmp_cli.config import compose_config
    from cnmp_cli.model.spec import build_spec

    naive_steps = 600 if quick else 300_000
    batched_steps = 300 if quick else 20_000
    figures = []
    curves: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        demos = _recorded(root)
        cfg, _ = compose_config([f"task.dataset={demos.path}"])
        spec = build_spec(demos, cfg.model.model_dump(), cfg.task.name)
        train_data = DemoTensors(demos.split("train"), spec)
        valid_data = DemoTensors(demos.split("valid"), spec)
        naive_curves = [  # validated every VAL_EVERY steps, as the batched runs
            naive_training(train_data, valid_data, spec, naive_steps, seed=r, val_every=VAL_EVERY)[2]
            for r in range(repeats)
        ]
        target = float(np.median([c[-1][2] for c in naive_curves]))  # the original's median final val_mae
        batched_curves = [
            _batched_training(demos.path, "obstacle2d", root / f"b{r}", batched_steps, [f"trainer.seed={r}"])
            for r in range(repeats)
        ]
        naive_times = [t for t in (_time_to(c, target) for c in naive_curves) if t is not None]
        times = [t for t in (_time_to(c, target) for c in batched_curves) if t is not None]
        figures.append(
            Figure(
                f"train to the original scheme's median val_mae after {naive_steps:,} steps ({target:.4f}), "
                "time to first reach it",
                "s",
                times or [float("nan")],
                f"original scheme (one demo, one target per step, Adam 1e-4), {naive_steps:,} steps",
                naive_times or [float("nan")],
                note=f"reached in {len(times)}/{repeats} batched and {len(naive_times)}/{repeats} original "
                f"runs; both validated every {VAL_EVERY} steps, validation time included",
            )
        )
        curves["naive"], curves["batched"] = naive_curves[0], batched_curves[0]
        figures.append(_step_figure(train_data, spec, cfg.trainer, repeats, 50 if quick else 200))
        # time to a fixed validation error against the number of demos
        scaling = []
        fixed = 0.05
        plan = [(10, "obstacle2d"), (100, "obstacle2d"), (1000, "rooms")]
        if quick:
            plan = [(10, "obstacle2d"), (20, "obstacle2d"), (20, "rooms")]
        for n, task in plan:
            data = _recorded(root, n, task)
            curve_n = _batched_training(data.path, task, root / f"n{n}-{task}", batched_steps)
            scaling.append({"demos": n, "task": task, "seconds": _time_to(curve_n, fixed), "curve": curve_n})
        curves["scaling"] = {"target_val_mae": fixed, "runs": scaling}
    return figures, curves


def plot_training(curves: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    for name in ("naive", "batched"):
        c = np.array(curves[name])
        ax.loglog(c[:, 1], c[:, 2], "-", label={"naive": "original scheme", "batched": "batched"}[name])
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("validation MAE")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax = axes[1]
    runs = curves["scaling"]["runs"]
    for i, r in enumerate(runs):
        label = f"{r['demos']} {r['task']}"
        if r["seconds"] is not None:
            ax.bar(label, r["seconds"], color="tab:blue")
            ax.annotate(f"{r['seconds']:.1f} s", (i, r["seconds"]), ha="center", va="bottom")
        else:  # not reached: the whole run, hatched, with the error it got to
            last = r["curve"][-1]
            ax.bar(label, last[1], color="white", edgecolor="tab:red", hatch="//")
            ax.annotate(
                f"not reached\n(val {last[2]:.3f} after {last[1]:.0f} s)",
                (i, last[1]),
                ha="center",
                va="bottom",
            )
    ax.set_yscale("log")
    ax.set_ylabel(f"seconds to val MAE {curves['scaling']['target_val_mae']}")
    ax.set_xlabel("demos (rooms: with images)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
