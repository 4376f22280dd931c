"""``train``: the batched, masked CNMP training loop over a run folder (``run.py``), new or resumed."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml

from cnmp_cli import run as run_folder
from cnmp_cli.batching import DemoTensors
from cnmp_cli.config import Config
from cnmp_cli.data.format import DemoSet, load_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.loggers import RunLoggers, check_kinds
from cnmp_cli.model.checkpoint import load_checkpoint, save_checkpoint
from cnmp_cli.model.cnmp import CNMP
from cnmp_cli.model.spec import ModelSpec, build_spec
from cnmp_cli.train.distributed import Distributed, check_fits_memory, choose_device
from cnmp_cli.train.resume import resume_config, resume_info
from cnmp_cli.train.signals import StopRequest, TrainingInterrupted
from cnmp_cli.train.splits import train_valid_demos
from cnmp_cli.train.steps import learning_rate, make_optimizer, optimization_step, training_batch
from cnmp_cli.train.validation import log_validation_figure, validation_mae


@dataclass
class TrainResult:
    """Where a training went and how well: its best val_mae at ``best_step``, ``steps`` run (trainer.steps,
    or fewer where trainer.patience stopped it), its wall time."""

    run_dir: Path
    best_val_mae: float
    best_step: int
    steps: int
    wall_s: float

    @property
    def best_at(self) -> str:
        """Where the best model came from, for a message: its step (0: the prior itself)."""
        return f"step {self.best_step}" + (
            " (the prior itself: model.start_at_prior)" if not self.best_step else ""
        )


def patience_over_at(step: int, best_step: int, patience: int | None, val_every: int) -> bool:
    """Whether ``trainer.patience`` ends a run validated at ``step`` whose best came at ``best_step``."""
    return patience is not None and step - best_step >= patience * val_every


@dataclass
class TrainingState:
    """What the loop carries from step to step, and what ``last`` saves of it."""

    run_dir: Path | None  # None on the ranks other than 0
    model: CNMP
    spec: ModelSpec
    optimizer: torch.optim.Optimizer
    gen: torch.Generator
    train_data: DemoTensors
    valid_data: DemoTensors
    start: int = 0
    best: float = float("inf")  # the trained network's best val_mae (what trainer.patience waits on) ...
    best_step: int = 0  # ... and its step
    prior_val: float = float("inf")  # the untrained network's val_mae where it is the prior (step 0)
    elapsed0: float = 0.0
    running: float | torch.Tensor = 0.0  # the loss summed since the last validation
    count: int = 0  # ... over so many steps
    stop: int = 0  # the step the loop ended at: trainer.steps, or earlier by trainer.patience
    t0: float = field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        return self.elapsed0 + time.perf_counter() - self.t0

    @property
    def chosen(self) -> tuple[float, int]:
        """(val_mae, step) of the best model: the trained network's best, or the prior (step 0) where its
        error is as low."""
        return (self.prior_val, 0) if self.prior_val <= self.best else (self.best, self.best_step)

    def save_best(self, step: int, val: float, dist: Distributed) -> None:
        """The network as it is at ``step`` is the best model, of validation error ``val``."""
        if dist.main:
            info = {"step": step, "val_mae": val, "run_dir": str(self.run_dir)}
            save_checkpoint(self.run_dir / run_folder.BEST, self.model, self.spec, info)

    def save_last(self, step: int, dist: Distributed) -> None:
        """The ``last`` checkpoint: weights, optimizer, generator and the loop's counters."""
        if not dist.main:
            return
        info = {  # best_*: the trained network's, which trainer.patience waits on (the prior may be better)
            "step": step,
            "best_val_mae": self.best,
            "best_step": self.best_step,
            "prior_val_mae": self.prior_val if math.isfinite(self.prior_val) else None,
            "elapsed_s": self.elapsed(),
            # the loss summed since the last validation, and over how many steps: a resumed run logs that
            # window's mean as an uninterrupted one does
            "window_loss": float(self.running),
            "window_steps": self.count,
        }
        state = {"optimizer": self.optimizer.state_dict(), "generator": self.gen.get_state()}
        save_checkpoint(self.run_dir / run_folder.LAST, self.model, self.spec, info, state)


def train(
    cfg: Config,
    raw: dict,
    overrides: list[str] | None = None,
    on_progress: Callable[[int, int, float, float], None] | None = None,
    log: Callable[[str], None] = print,
) -> TrainResult:
    """Train a CNMP as ``cfg`` says and write a run folder; returns where and how well.

    ``raw`` is the plain composed config (written as ``config.yaml``); ``on_progress(step, steps, loss,
    val_mae)`` is called every few steps. With ``cfg.trainer.resume`` the run continues from its ``last``
    checkpoint, bit for bit as if it had never stopped (on CPU).
    """
    overrides = list(overrides or [])
    resume_dir = None
    if cfg.trainer.resume:
        cfg, raw, resume_dir, overrides = resume_config(cfg.trainer.resume, overrides)
    tr = cfg.trainer
    kinds = check_kinds(tr.loggers)  # an unknown or missing logger fails before any folder exists
    device = choose_device(tr.device)
    if device.type == "cuda" and "LOCAL_RANK" in os.environ:  # torchrun: one GPU per local rank
        device = torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    dist = Distributed.from_env(device)
    if tr.batch_size % dist.world:
        raise CnmpError(
            f"trainer.batch_size={tr.batch_size}: not divisible by the {dist.world} processes, "
            "expected a multiple of --nproc"
        )
    demos = _training_demos(cfg, dist, log)
    torch.manual_seed(tr.seed)
    gen = torch.Generator(device=device).manual_seed(tr.seed)
    if resume_dir is None:
        state = _new_run(cfg, raw, overrides, demos, device, gen, dist, log)
    else:
        state = _resumed_run(cfg, resume_dir, overrides, demos, device, gen, dist)
    try:
        loggers = RunLoggers(
            state.run_dir if dist.main else None,
            kinds,
            raw,
            run_name=f"{cfg.task.name}/{state.run_dir.name}" if dist.main else "",
            resume_step=state.start if resume_dir is not None else None,
        )
        _loop(state, cfg, loggers, dist, on_progress)
    finally:
        dist.close()
    return TrainResult(state.run_dir, *state.chosen, state.stop, state.elapsed())


def _training_demos(cfg: Config, dist: Distributed, log: Callable[[str], None]) -> DemoSet:
    """The demo file of ``cfg.task``, checked to hold demos of that task."""
    demos = load_demos(cfg.task.dataset)
    if not demos.demos:
        raise CnmpError(f"{demos.path}: holds no demos yet; record some with cnmp record")
    recorded = demos.task.get("name")
    if recorded and recorded != cfg.task.name:
        raise CnmpError(f"{demos.path}: recorded for task {recorded!r}, but task.name is {cfg.task.name!r}")
    if not recorded and dist.main:
        log(
            f"note: {demos.path} records no task name; the run is filed under task.name={cfg.task.name} "
            f"(data={demos.path} names it after the file)"
        )
    return demos


def _new_run(cfg, raw, overrides, demos, device, gen, dist, log) -> TrainingState:
    """A new run folder with ``config.yaml`` and ``overrides.yaml``, a network initialized from the seed."""
    tr = cfg.trainer
    run_dir, made = run_folder.new_run_dir(cfg.run_dir, cfg.task.name) if dist.main else (None, None)
    try:  # a failure before the first checkpoint leaves no folder behind
        train_demos, valid_demos = train_valid_demos(
            demos, tr.seed, run_dir, log if dist.main else lambda m: None
        )
        spec = build_spec(demos, cfg.model.model_dump(), cfg.task.name, train_demos)
        check_fits_memory(spec.config, tr)
        model = CNMP(spec.config).to(device)
        train_data = DemoTensors(train_demos, spec, device)
        valid_data = DemoTensors(valid_demos, spec, device)
    except BaseException:
        if run_dir is not None:
            run_folder.remove_new_run_dir(run_dir, made)
        raise
    if dist.main:
        (run_dir / run_folder.CONFIG).write_text(yaml.safe_dump(raw, sort_keys=False))
        run_folder.record_overrides(run_dir, 0, overrides)
    optimizer = make_optimizer(model, tr)
    return TrainingState(run_dir, model, spec, optimizer, gen, train_data, valid_data)


def _resumed_run(cfg, run_dir, overrides, demos, device, gen, dist) -> TrainingState:
    """The state of ``run_dir``'s ``last`` checkpoint; ``overrides.yaml`` records the resume and
    ``metrics.csv`` is cut back to its step."""
    tr = cfg.trainer
    model, spec, info, saved = load_checkpoint(run_dir / run_folder.LAST, device=str(device))
    where = run_dir / f"{run_folder.LAST}.json"
    start, best, best_step, prior, elapsed0 = resume_info(info, where, tr.steps)
    model.train()
    optimizer = make_optimizer(model, tr)
    try:
        optimizer.load_state_dict(saved["optimizer"])
        gen.set_state(saved["generator"].cpu())
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        raise CnmpError(f"{where}: its optimizer or generator state does not fit ({exc})") from None
    train_demos, valid_demos = train_valid_demos(demos, tr.seed, run_dir, lambda m: None)
    train_data = DemoTensors(train_demos, spec, device)
    valid_data = DemoTensors(valid_demos, spec, device)
    if dist.main:  # config.yaml stays as the run was started; overrides.yaml records the resume
        history = run_folder.overrides_history(run_dir)  # both read and checked before either is written
        rows = run_folder.metrics_rows(run_dir / run_folder.METRICS, start)
        run_folder.record_overrides(run_dir, start, overrides, history)
        run_folder.write_metrics(run_dir / run_folder.METRICS, rows)
    state = TrainingState(
        run_dir, model, spec, optimizer, gen, train_data, valid_data, start, best, best_step
    )
    state.elapsed0, state.prior_val = elapsed0, prior
    state.running, state.count = float(info.get("window_loss", 0.0)), int(info.get("window_steps", 0))
    return state


def _loop(s: TrainingState, cfg: Config, loggers: RunLoggers, dist: Distributed, on_progress) -> None:
    """Steps ``s.start + 1`` to ``trainer.steps``: validate every ``val_every``, keep the best, save ``last``
    every ``checkpoint_every``, stop cleanly on a signal, and after ``patience`` validations without a new
    best (``last`` saved there; resumed with trainer.patience=null, it goes on as the full run did)."""
    tr = cfg.trainer
    net = s.model
    if dist.world > 1:  # every rank draws the same global batch and trains on its slice of it
        net = torch.nn.parallel.DistributedDataParallel(s.model)
    share = slice(dist.rank * tr.batch_size // dist.world, (dist.rank + 1) * tr.batch_size // dist.world)
    s.t0 = time.perf_counter()
    s.model.train()
    metrics = run_folder.MetricsLog(s.run_dir / run_folder.METRICS if dist.main else None)
    val = float("nan")
    s.stop = s.start
    with metrics, loggers, StopRequest() as stop:
        if s.start == 0 and s.model.starts_at_prior:  # the prior itself competes for the best model
            s.prior_val = validation_mae(s.model, s.valid_data, s.spec, tr.val_condition_at)
            if not np.isfinite(s.prior_val):
                raise CnmpError(f"the prior's validation error is {s.prior_val}; check the demos' values")
            s.save_best(0, s.prior_val, dist)
        for step in range(s.start + 1, tr.steps + 1):
            for group in s.optimizer.param_groups:
                group["lr"] = learning_rate(tr, step)
            batch = training_batch(s.train_data, s.gen, tr).rows(share)
            loss = optimization_step(net, s.optimizer, batch, tr)
            s.running += loss  # no device sync per step; read at validation
            s.count += 1
            s.stop = step
            validated = step % tr.val_every == 0 or step == tr.steps
            if validated:
                val = _validate(s, step, tr, metrics, loggers, dist)
            patience_over = validated and patience_over_at(step, s.best_step, tr.patience, tr.val_every)
            if step % tr.checkpoint_every == 0 or step == tr.steps or patience_over:
                s.save_last(step, dist)
            if on_progress and (step % 50 == 0 or step == tr.steps):
                on_progress(step, tr.steps, loss.item(), val)
            if dist.any(stop.requested):
                s.save_last(step, dist)
                raise TrainingInterrupted(s.run_dir, step, stop.signum)
            if patience_over:
                break
        if dist.main:
            loggers.artifact(s.run_dir / run_folder.BEST)
            loggers.artifact(s.run_dir / run_folder.LAST)


def _validate(s: TrainingState, step: int, tr, metrics, loggers: RunLoggers, dist: Distributed) -> float:
    """Validation at ``step``: logs the window's loss and the validation error, saves the best model, and
    starts a new window; returns the error (user units)."""
    val = validation_mae(s.model, s.valid_data, s.spec, tr.val_condition_at)
    s.running = dist.mean(float(s.running))
    if not np.isfinite(val) or not np.isfinite(s.running):
        raise CnmpError(
            f"training diverged at step {step} (loss {s.running / s.count}); "
            "lower trainer.lr or raise model.sigma_min"
        )
    elapsed = s.elapsed()
    metrics.write(step, s.running / s.count, val, elapsed)
    loggers.metrics(
        step,
        {"loss": s.running / s.count, "val_mae": val, "lr": learning_rate(tr, step), "elapsed_s": elapsed},
    )
    if loggers.draws:
        log_validation_figure(loggers, step, s.model, s.valid_data, s.spec)
    if val < s.best:  # a new best of the trained network (what trainer.patience waits on) ...
        s.best, s.best_step = val, step
        if s.chosen == (val, step):  # ... and the best model, unless the prior's error is as low
            s.save_best(step, val, dist)
    s.running, s.count = 0.0, 0
    return val
