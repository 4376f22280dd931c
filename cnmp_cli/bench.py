"""``cnmp bench``: the benchmark suite. Every figure is timed next to its baseline in the same run, as the
median and min-max of several repeats, and written as a rich table, JSON and PNG plots.

- inference: the frozen predictor (``cnmp_cli.model.frozen``) against eager per-call torch of the same
  model (fp32, one thread, 128 wide): a 200-step trajectory from 5 observations, one control tick (add
  the current observation, query the next step), 1000 trajectories batched vs one by one, a checkpoint
  load with its SHA-256 check against one without; and the time
  against the number of observations (1-100) and of query points (10-10 000).
- training: batched, masked training against the original scheme (one demo, one target per step, Adam
  1e-4), to the validation error the original reaches after its steps; one training step with the
  trainer's fused Adam against PyTorch's per-tensor Adam; and the time to a fixed validation error against
  the number of demos.
- sim: physics steps/s; demos recorded/s of the robot tasks at 1 worker (with the share of the time spent
  in ``stepSimulation``) and at N workers against 1; an experiment's test episodes with ``--jobs`` against
  serial.
- cli: the start-up of ``cnmp --help`` and ``cnmp record --help`` in fresh processes, against importing what
  the package loaded eagerly before its names became lazy.

Run it as ``cnmp bench`` (it re-executes itself with one BLAS/OpenMP thread unless ``--threads`` says so).
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from cnmp_cli.model.cnmp import CNMP, Batch, CNMPConfig, gaussian_nll
from cnmp_cli.model.frozen import FrozenCNMP


@dataclass
class Figure:
    """One measured figure: median and spread of ``values`` (seconds, or a rate), and its baseline."""

    name: str
    unit: str
    values: list[float]
    baseline: str = ""
    baseline_values: list[float] | None = None
    higher_is_better: bool = False
    note: str = ""

    @property
    def median(self) -> float:
        return float(np.median(self.values))

    @property
    def ratio(self) -> float | None:
        """How many times better than the baseline (speed-up, or rate ratio)."""
        if not self.baseline_values:
            return None
        base = float(np.median(self.baseline_values))
        return self.median / base if self.higher_is_better else base / self.median

    def to_json(self) -> dict:
        return {**asdict(self), "median": self.median, "ratio": self.ratio}


def timed(fn: Callable[[], object], repeats: int, inner: int) -> list[float]:
    """Seconds per call of ``fn``: ``repeats`` medians-to-be, each the mean over ``inner`` calls."""
    fn()  # warm up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner)
    return out


# --- inference -------------------------------------------------------------------------------------------
def _model(sm_dim: int = 9, param_dim: int = 2, seed: int = 0) -> CNMP:
    torch.manual_seed(seed)
    # PyTorch's initialization, the model that the committed inference figures were measured on: the
    # default model.time_init places every first-layer bend inside [0, 1], as training does anyway
    return CNMP(CNMPConfig(sm_dim=sm_dim, param_dim=param_dim, time_init=0.0)).eval()


def _observations(rng: np.random.Generator, n: int, sm_dim: int):
    return rng.random(n).astype(np.float32), rng.standard_normal((n, sm_dim)).astype(np.float32)


def _eager(model: CNMP, obs_t: np.ndarray, obs_y: np.ndarray, query: np.ndarray, params: np.ndarray):
    """The per-call torch baseline: numpy in, one forward under no_grad, numpy out."""
    with torch.no_grad():
        n = len(obs_t)
        mu, sigma = model(
            Batch(
                torch.from_numpy(obs_t)[None, :, None],
                torch.from_numpy(obs_y)[None],
                torch.ones(1, n, obs_y.shape[1]),
                torch.ones(1, n),
                torch.from_numpy(query)[None, :, None],
                torch.from_numpy(params)[None],
            )
        )
        return mu[0].numpy(), sigma[0].numpy()


def _frozen(net: FrozenCNMP, obs_t, obs_y, query, params):
    cond = net.condition(net.context(params, None))
    cond.add_many(obs_t, obs_y, np.ones_like(obs_y))
    return cond.predict(query)


def bench_inference(repeats: int = 7, quick: bool = False) -> tuple[list[Figure], dict]:
    """The inference figures and the scaling curves (for ``plot_scaling``)."""
    rng = np.random.default_rng(0)
    model = _model()
    net = FrozenCNMP(model)
    D = model.config.sm_dim
    params = rng.standard_normal(2).astype(np.float32)
    obs_t, obs_y = _observations(rng, 5, D)
    query = np.linspace(0, 1, 200, dtype=np.float32)
    inner = 20 if quick else 200
    mu_e, _ = _eager(model, obs_t, obs_y, query, params)
    mu_f, _ = _frozen(net, obs_t, obs_y, query, params)
    max_diff = float(np.abs(mu_e - mu_f).max())
    figures = [
        Figure(
            "200-step trajectory from 5 observations",
            "s",
            timed(lambda: _frozen(net, obs_t, obs_y, query, params), repeats, inner),
            "eager torch per call",
            timed(lambda: _eager(model, obs_t, obs_y, query, params), repeats, inner),
            note=f"max |frozen - torch| {max_diff:.1e}",
        )
    ]
    # one control tick: 5 fixed observations, add the current one, query t + dt
    live = net.condition(net.context(params, None))
    ones = np.ones(D, dtype=np.float32)
    for t, y in zip(obs_t, obs_y, strict=True):
        live.add(float(t), y, ones)
    now_y = rng.standard_normal(D).astype(np.float32)
    next_t = np.array([0.51], dtype=np.float32)
    tick_t = np.append(obs_t, np.float32(0.5))
    tick_y = np.vstack([obs_y, now_y])
    figures.append(
        Figure(
            "control tick (add the current observation, query the next step)",
            "s",
            timed(lambda: live.predict(next_t, extra=live.encode(0.5, now_y, ones)), repeats, inner * 5),
            "eager torch per call",
            timed(lambda: _eager(model, tick_t, tick_y, next_t, params), repeats, inner),
        )
    )
    figures += predictor_ticks(repeats, inner * 5)
    figures.append(image_context(repeats, inner))
    figures.append(checkpoint_load(repeats, max(1, inner // 10)))
    # 1000 trajectories: one batched frozen pass vs one eager call each
    B = 100 if quick else 1000
    bt = rng.random((B, 5)).astype(np.float32)
    by = rng.standard_normal((B, 5, D)).astype(np.float32)
    bp = rng.standard_normal((B, 2)).astype(np.float32)
    ones_b = np.ones_like(by)

    def one_by_one():
        for i in range(B):
            _eager(model, bt[i], by[i], query, bp[i])

    figures.append(
        Figure(
            f"{B} trajectories of 200 steps, batched",
            "trajectories/s",
            [
                B / s
                for s in timed(lambda: net.predict_batch(bt, by, ones_b, bp, query), max(3, repeats // 2), 1)
            ],
            "eager torch, one call each",
            [B / s for s in timed(one_by_one, max(3, repeats // 2), 1)],
            higher_is_better=True,
        )
    )
    curves: dict[str, dict[str, list[float]]] = {"observations": {}, "queries": {}}
    sizes_obs = [1, 2, 5, 10, 20, 50, 100]
    sizes_q = [10, 30, 100, 300, 1000, 3000, 10000]
    paths = {"frozen": (_frozen, net), "eager": (_eager, model)}

    def curve_point(key: str, name: str, t_, y_, q_, reps: int) -> None:
        fn, target = paths[name]
        seconds = timed(lambda: fn(target, t_, y_, q_, params), 3, reps)
        curves[key].setdefault(name, []).append(float(np.median(seconds)))

    for n in sizes_obs:
        t_n, y_n = _observations(rng, n, D)
        for name in paths:
            curve_point("observations", name, t_n, y_n, query, inner // 4 or 1)
    for m in sizes_q:
        q_m = np.linspace(0, 1, m, dtype=np.float32)
        for name in paths:
            curve_point("queries", name, obs_t, obs_y, q_m, max(1, (inner // 4) * 200 // m))
    curves["observations"]["sizes"] = sizes_obs
    curves["queries"]["sizes"] = sizes_q
    return figures, curves


def predictor_ticks(repeats: int, inner: int, members: int = 3) -> list[Figure]:
    """A control tick as ``cnmp execute`` runs it (``Conditioned.predict`` in the user's units, the current
    observation counted in the call) with a γ trend (``model.param_trend``, as §7.4 trains), against the
    same model without it; and for an ``Ensemble`` of ``members`` such models, against one."""
    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.checkpoint import ModelSpec
    from cnmp_cli.model.normalizer import TREND_KNOTS, Normalizer
    from cnmp_cli.predict import Ensemble, Observation, Predictor

    sm = [Channel("joints", 6, "motor"), Channel("gripper", 1, "motor"), Channel("fingers", 2, "sensor")]
    gamma = [Channel("h_o", 1, "param"), Channel("h_w", 1, "param")]
    rng = np.random.default_rng(1)
    stats = [np.full(n, v, dtype=np.float32) for n, v in ((9, 0.0), (9, 1.0), (2, 0.0), (2, 1.0))]
    trend = Normalizer(*stats, rng.standard_normal((TREND_KNOTS, 1 + 2, 9)).astype(np.float32))
    models = [_model(seed=k) for k in range(members)]
    predictors = [Predictor(m, ModelSpec(m.config, sm, gamma, None, trend)) for m in models]
    plain = Predictor(models[0], ModelSpec(models[0].config, sm, gamma, None, Normalizer(*stats)))
    starts = [Observation(float(t), {"joints": rng.standard_normal(6)}) for t in rng.random(5)]
    now = Observation(0.5, {"fingers": rng.standard_normal(2)})
    params, query = np.array([3.0, 3.0]), np.array([0.5, 0.51, 1.0])
    one = predictors[0].condition(starts, params)
    without = plain.condition(starts, params)
    together = Ensemble(predictors).condition(starts, params)
    one_times = timed(lambda: one.predict(query, now), repeats, inner)
    return [
        Figure(
            "control tick through the predictor, with a γ trend",
            "s",
            one_times,
            "the same model without it",
            timed(lambda: without.predict(query, now), repeats, inner),
            note="model.param_trend's cost at inference (ratio below 1: slower)",
        ),
        Figure(
            f"control tick through the predictor, an ensemble of {members}",
            "s",
            timed(lambda: together.predict(query, now), repeats, inner),
            "one model through the predictor",
            one_times,
            note="the ensemble's cost at inference (ratio below 1: slower)",
        ),
    ]


def checkpoint_load(repeats: int, inner: int) -> Figure:
    """Loading a checkpoint (``load_checkpoint``: model.json, the weights' SHA-256 and header shapes, the
    weights) against the same load of a copy written before the hash (version 1: no SHA-256 to check)."""
    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.checkpoint import ModelSpec, load_checkpoint, save_checkpoint
    from cnmp_cli.model.normalizer import Normalizer

    model = _model()
    sm = [Channel("joints", 6, "motor"), Channel("gripper", 1, "motor"), Channel("fingers", 2, "sensor")]
    gamma = [Channel("h_o", 1, "param"), Channel("h_w", 1, "param")]
    stats = [np.full(n, v, dtype=np.float32) for n, v in ((9, 0.0), (9, 1.0), (2, 0.0), (2, 1.0))]
    with tempfile.TemporaryDirectory() as tmp:
        hashed, unhashed = Path(tmp) / "model", Path(tmp) / "old" / "model"
        save_checkpoint(hashed, model, ModelSpec(model.config, sm, gamma, None, Normalizer(*stats)), {})
        unhashed.parent.mkdir()
        unhashed.with_suffix(".safetensors").write_bytes(hashed.with_suffix(".safetensors").read_bytes())
        meta = json.loads(hashed.with_suffix(".json").read_text())
        del meta["weights_sha256"]
        unhashed.with_suffix(".json").write_text(json.dumps(meta | {"version": 1}))
        size_kb = hashed.with_suffix(".safetensors").stat().st_size / 1024
        return Figure(
            "checkpoint load with its SHA-256 check",
            "s",
            timed(lambda: load_checkpoint(hashed), repeats, inner),
            "the same load without the check (a checkpoint written before it)",
            timed(lambda: load_checkpoint(unhashed), repeats, inner),
            note=f"the hash's cost on a {size_kb:.0f} KiB weights file (ratio below 1: slower)",
        )


def image_context(repeats: int, inner: int) -> Figure:
    """One 32x32 RGB image into the context (``FrozenCNMP.context``, once per new image: ur10-visual's
    size), with ``model.image_head=keypoints`` against the default ``flatten``."""
    image = np.random.default_rng(2).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    nets = {}
    for head in ("keypoints", "flatten"):
        torch.manual_seed(0)
        nets[head] = FrozenCNMP(CNMP(CNMPConfig(sm_dim=4, image_shape=(32, 32, 3), image_head=head)).eval())
    return Figure(
        "image into the context (32x32 RGB), keypoint head",
        "s",
        timed(lambda: nets["keypoints"].context(None, image), repeats, inner),
        "the flatten head",
        timed(lambda: nets["flatten"].context(None, image), repeats, inner),
        note="model.image_head=keypoints's cost per new image (ratio below 1: slower)",
    )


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
    from cnmp_cli.train import build_spec

    naive_steps = 600 if quick else 300_000
    batched_steps = 300 if quick else 20_000
    figures = []
    curves: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        demos = _recorded(root)
        cfg, _ = compose_config([f"task.dataset={demos.path}"])
        spec = build_spec(demos, cfg)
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


# --- simulator -------------------------------------------------------------------------------------------
def steps_per_second(controlled: bool, n: int = 4800) -> float:
    """Physics steps/s of the UR10 world, bare or under PD control with an object on the table."""
    from cnmp_cli.sim.world import HOME, World

    w = World()
    try:
        if controlled:
            w.add_box((0.05, 0.05, 0.08), 1.0, (0.7, 0.1, 0.04))
        t0 = time.perf_counter()
        for i in range(n):
            if controlled:
                w.command(HOME + 0.3 * np.sin(i / 240))
            w.step()
        return n / (time.perf_counter() - t0)
    finally:
        w.close()


def physics_share(task: str, n_demos: int, seed: int = 0) -> float:
    """Percent of the time of ``n_demos`` demos of ``task`` (made in this process, after one that builds
    the simulated world) spent in ``stepSimulation``."""
    from cnmp_cli.record import DemoJob, make_demo
    from cnmp_cli.sim.world import physics_clock
    from cnmp_cli.tasks import close_open_tasks

    def job(i: int) -> DemoJob:
        return DemoJob(task, (), i, "train", n_demos + 1, None, seed)

    try:
        make_demo(job(0))
        with physics_clock() as physics:
            t0 = time.perf_counter()
            for i in range(1, n_demos + 1):
                make_demo(job(i))
            seconds = time.perf_counter() - t0
    finally:
        close_open_tasks()
    return 100 * physics[0] / seconds


def _stop_workers() -> None:
    """Shut the local worker processes down, so that the next parallel run starts them as a command does."""
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=True)


SIM_TASKS = ("ur10-pick-place", "ur10-containers", "ur10-visual")


def bench_sim(repeats: int = 3, quick: bool = False) -> tuple[list[Figure], dict]:
    """Physics steps/s; per robot task demos/s at 1 worker (with the share of its time in
    ``stepSimulation``) and at as many workers as cores (against 1 worker); the wall time of evaluating an
    experiment's test episodes with ``--jobs`` against serial."""
    from cnmp_cli.parallel import cores
    from cnmp_cli.record import record

    n = 480 if quick else 4800
    figures = [
        Figure(
            "physics steps/s, arm only",
            "steps/s",
            [steps_per_second(False, n) for _ in range(repeats)],
            higher_is_better=True,
        ),
        Figure(
            "physics steps/s, PD control + object",
            "steps/s",
            [steps_per_second(True, n) for _ in range(repeats)],
            higher_is_better=True,
        ),
    ]
    workers, n_demos = max(2, cores()), 2 if quick else 24
    for task in SIM_TASKS[:1] if quick else SIM_TASKS:  # --quick: a smoke run of one task
        rates = {"serial": [], "parallel": [], "serial steady": [], "parallel steady": []}
        share, attempts, successes = [], 0, 0
        for r in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                for kind, n_workers in (("serial", 1), ("parallel", workers)):
                    arrivals: list[float] = []
                    report = record(
                        task,
                        Path(tmp) / f"{kind}.h5",
                        n_demos=n_demos,
                        n_valid=0,
                        seed=r,
                        workers=n_workers,
                        on_demo=lambda done, total, arrivals=arrivals: arrivals.append(time.perf_counter()),
                    )
                    rates[kind].append(report.recorded / report.seconds)
                    if len(arrivals) > 1:  # after the first demo: without start-up
                        rates[f"{kind} steady"].append((len(arrivals) - 1) / (arrivals[-1] - arrivals[0]))
                    if kind == "serial":
                        attempts += report.attempts
                        successes += report.successes
            _stop_workers()
            share.append(physics_share(task, max(1, n_demos // 2), seed=r))
        figures += [
            Figure(
                f"{task} demos/s, 1 worker",
                "demos/s",
                rates["serial"],
                higher_is_better=True,
                note=f"{n_demos} demos, the command's wall time; expert success before retries "
                f"{successes}/{attempts}",
            ),
            Figure(
                f"{task} demos/s, {workers} workers",
                "demos/s",
                rates["parallel"],
                baseline="1 worker",
                baseline_values=rates["serial"],
                higher_is_better=True,
                note="the command's wall time, worker start-up included",
            ),
        ]
        if rates["parallel steady"]:
            figures.append(
                Figure(
                    f"{task} demos/s, {workers} workers, after the first demo",
                    "demos/s",
                    rates["parallel steady"],
                    baseline="1 worker, after the first demo",
                    baseline_values=rates["serial steady"],
                    higher_is_better=True,
                    note="from the first demo written to the last: without start-up",
                )
            )
        figures.append(
            Figure(
                f"{task} share of a demo's time in stepSimulation",
                "%",
                share,
                higher_is_better=True,
                note=f"{max(1, n_demos // 2)} demos after one that builds the world",
            )
        )
    figures.append(_bench_episodes(repeats, quick, workers))
    return figures, {}


def _bench_episodes(repeats: int, quick: bool, jobs: int) -> Figure:
    """Wall time of ``cnmp reproduce ur10-containers --run RUN`` (its test episodes, with a model trained
    here on a small recording) with ``--jobs`` against serial."""
    from cnmp_cli.experiments import reproduce

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = _recorded(root, 4 if quick else 24, "ur10-containers").path
        run = _train_run(data, "ur10-containers", root / "run", 100 if quick else 1500)
        times = {1: [], jobs: []}
        for r in range(repeats):
            for j in (1, jobs):
                t0 = time.perf_counter()
                reproduce(
                    ["ur10-containers"], root / f"rep{r}-{j}", quick, log=lambda *_: None, run=run, jobs=j
                )
                times[j].append(time.perf_counter() - t0)
                _stop_workers()
    return Figure(
        f"reproduce ur10-containers --run, --jobs {jobs}",
        "s",
        times[jobs],
        baseline="serial",
        baseline_values=times[1],
        note=f"{4 if quick else 40} test episodes, worker start-up included",
    )


# --- start-up --------------------------------------------------------------------------------------------
EAGER_IMPORTS = (  # what `cnmp --help` loaded before the package's names became lazy: the baseline
    "cnmp_cli.config, cnmp_cli.data.format, cnmp_cli.tasks, cnmp_cli.model.cnmp, cnmp_cli.predict, "
    "cnmp_cli.record, cnmp_cli.train, cnmp_cli.cli"
)


def _wall(command: list[str]) -> float:
    import subprocess
    import sys

    t0 = time.perf_counter()
    subprocess.run([sys.executable, *command], check=True, capture_output=True)
    return time.perf_counter() - t0


def bench_cli(repeats: int = 5, quick: bool = False) -> tuple[list[Figure], dict]:
    """Wall time of ``cnmp --help`` and ``cnmp record --help`` (fresh processes) against importing what the
    eager package loaded at start-up."""
    n = max(repeats, 5)
    baseline = [_wall(["-c", f"import {EAGER_IMPORTS}"]) for _ in range(n)]
    figures = [
        Figure(
            f"cnmp {args}",
            "s",
            [_wall(["-m", "cnmp_cli.cli", *args.split()]) for _ in range(n)],
            "importing the eager package (torch, numba, h5py, ...)",
            baseline,
        )
        for args in ("--help", "record --help")
    ]
    return figures, {}


SUITES = {"inference": bench_inference, "training": bench_training, "sim": bench_sim, "cli": bench_cli}


# --- output ----------------------------------------------------------------------------------------------
def _format(value: float, unit: str) -> str:
    if unit == "s":
        if value < 1e-3:
            return f"{value * 1e6:,.1f} µs"
        return f"{value * 1e3:,.2f} ms" if value < 1 else f"{value:,.2f} s"
    return f"{value:,.1f} {unit}"


def report(figures: list[Figure], title: str):
    """A rich table of the figures."""
    from rich.table import Table

    table = Table(title=title)
    for col in COLUMNS:
        table.add_column(col)
    for f in figures:
        table.add_row(*_cells(f.to_json()))
    return table


COLUMNS = ("figure", "median", "min-max", "baseline", "baseline median", "ratio", "note")


def _cells(f: dict) -> list[str]:
    """One figure (as in bench.json) as the cells of ``COLUMNS``."""
    base, ratio, unit = f.get("baseline_values"), f.get("ratio"), f["unit"]
    return [
        f["name"],
        _format(f["median"], unit),
        f"{_format(min(f['values']), unit)} - {_format(max(f['values']), unit)}",
        f.get("baseline", ""),
        _format(float(np.median(base)), unit) if base else "",
        f"{ratio:.1f}x" if ratio is not None and np.isfinite(ratio) else "",
        f.get("note", ""),
    ]


def plot_inference(curves: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in (
        (axes[0], "observations", "observations (200 queries)"),
        (axes[1], "queries", "query points (5 observations)"),
    ):
        sizes = curves[key]["sizes"]
        for name in ("frozen", "eager"):
            ax.loglog(sizes, np.array(curves[key][name]) * 1e6, "o-", label=name)
        ax.set_xlabel(label)
        ax.set_ylabel("µs per trajectory")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("CNMP inference time, fp32, one thread")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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


def rerun_with_threads(threads: int) -> int | None:
    """None when this process computes with ``threads`` threads (torch's set here); else the exit code of
    this command rerun in a process whose BLAS/OpenMP pools have that many (they are fixed at import)."""
    import os
    import subprocess
    import sys

    if os.environ.get("CNMP_BENCH_THREADS") != str(threads):
        env = {**os.environ, "CNMP_BENCH_THREADS": str(threads)}
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(threads)
        return subprocess.run([sys.executable, "-m", "cnmp_cli.cli", *sys.argv[1:]], env=env).returncode
    torch.set_num_threads(threads)
    return None


def run(suites: list[str], repeats: int, quick: bool, out: Path, console) -> dict:
    """Run the named suites, print their tables, write ``out``/bench.json and the plots."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench.json"
    try:  # the suites not run now keep their last results
        results = json.loads(path.read_text()) if path.exists() else {}
    except json.JSONDecodeError:
        results = {}
    results.update({"torch_threads": torch.get_num_threads(), "quick": quick})
    from rich.console import Console

    console = Console(width=max(console.width, 170))
    for name in suites:
        figures, curves = SUITES[name](repeats=repeats, quick=quick)
        console.print(report(figures, f"cnmp bench {name}: median and min-max of {repeats} runs"))
        results[name] = {
            "figures": [f.to_json() for f in figures],
            "curves": curves,
            "when": time.strftime("%Y-%m-%d %H:%M"),
            "repeats": repeats,
        }
        if name == "inference":
            console.print(f"wrote {plot_inference(curves, out / 'inference.png')}")
        if name == "training":
            console.print(f"wrote {plot_training(curves, out / 'training.png')}")
    path.write_text(json.dumps(results, indent=1, default=float))
    console.print(f"wrote {path}")
    console.print(f"wrote {write_markdown(results, out / 'bench.md')}")
    return results


def write_markdown(results: dict, path: Path) -> Path:
    """``bench.md``: every suite's figures from ``bench.json`` as markdown tables (what the README links)."""
    lines = [
        "# cnmp bench",
        "",
        f"torch threads: {results.get('torch_threads')}; written by `cnmp bench`.",
        "",
    ]
    for name in SUITES:
        if name not in results:
            continue
        suite = results[name]
        lines += [
            f"## {name} (`cnmp bench {name}"
            + (f" --repeats {suite['repeats']}`" if "repeats" in suite else "`")
            + (f", {suite['when']})" if "when" in suite else ")"),
            "",
            "| " + " | ".join(COLUMNS) + " |",
            "| " + " | ".join("---" for _ in COLUMNS) + " |",
        ]
        lines += ["| " + " | ".join(_cells(f)) + " |" for f in suite["figures"]]
        lines.append("")
    path.write_text("\n".join(lines))
    return path
