"""``train``: the batched, masked CNMP training loop and the run folder.

A run folder ``runs/<task>/<stamp>/`` holds ``config.yaml`` (resolved), ``overrides.yaml``,
``metrics.csv``, ``model.safetensors``/``model.json`` (the best model by validation) and
``last.safetensors``/``last.json`` (the latest state with optimizer and RNG, for ``trainer.resume``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from cnmp_cli import run as run_folder
from cnmp_cli.batching import DemoTensors
from cnmp_cli.config import Config, TrainerConfig, merge_overrides, override_value
from cnmp_cli.data.files import read_text
from cnmp_cli.data.format import DemoSet, load_demos, offsets, sample_index
from cnmp_cli.errors import CnmpError
from cnmp_cli.loggers import RunLoggers, check_kinds
from cnmp_cli.model.checkpoint import ModelSpec, load_checkpoint, save_checkpoint
from cnmp_cli.model.cnmp import CNMP, Batch, CNMPConfig, gaussian_nll, parameter_shapes
from cnmp_cli.model.normalizer import Normalizer


@dataclass
class TrainResult:
    run_dir: Path
    best_val_mae: float
    best_step: int
    steps: int
    wall_s: float


def build_spec(demos: DemoSet, cfg: Config, train_demos: list | None = None) -> ModelSpec:
    """Architecture and normalization for ``demos`` (statistics over ``train_demos``, by default the
    training split)."""
    images = demos.by_role("image")
    if len(images) > 1:
        raise CnmpError(f"{demos.path}: {len(images)} image channels, the model takes at most one")
    params = demos.by_role("param")
    train_demos = train_demos or demos.split("train") or demos.demos
    sm_channels = demos.sm_channels
    config = CNMPConfig(
        **cfg.model.model_dump(),
        sm_dim=sum(c.dim for c in sm_channels),
        param_dim=sum(c.dim for c in params),
        image_shape=tuple(train_demos[0].obs[images[0].name].shape[1:]) if images else None,
    )
    norm = Normalizer.fit(
        np.concatenate([d.sm(sm_channels) for d in train_demos]),
        offsets(sm_channels),
        np.stack([d.params for d in train_demos]) if params else None,
    )
    if params and config.param_trend:
        norm = norm.with_param_trend(
            [d.phase() for d in train_demos],
            [d.sm(sm_channels) for d in train_demos],
            np.stack([d.params for d in train_demos]),
        )
    return ModelSpec(
        config,
        sm_channels,
        params,
        images[0] if images else None,
        norm,
        task=cfg.task.name,
        duration_s=float(np.mean([d.t[-1] - d.t[0] for d in train_demos])),
        sm_range=np.stack(
            [
                np.min([d.sm(sm_channels).min(0) for d in train_demos], axis=0),
                np.max([d.sm(sm_channels).max(0) for d in train_demos], axis=0),
            ]
        ).astype(np.float32),
        param_range=np.stack(
            [np.min([d.params for d in train_demos], axis=0), np.max([d.params for d in train_demos], axis=0)]
        ).astype(np.float32)
        if params
        else None,
    )


@torch.no_grad()
def validation_mae(model: CNMP, data: DemoTensors, spec: ModelSpec, condition_at=(0.0,)) -> float:
    """Whole-trajectory mean absolute error (user units) of each demo conditioned on every SM channel of
    its samples at the fractions ``condition_at`` (K,) of its length (default its first point)."""
    was_training = model.training
    model.eval()
    J, L = data.t.shape
    lengths = data.lengths.tolist()
    index = torch.tensor(  # (J, K): the samples at those fractions
        [[sample_index(f, n) for f in condition_at] for n in lengths], device=data.device
    )
    rows = torch.arange(J, device=data.device)
    obs_y = data.sm[rows.unsqueeze(1), index]  # (J, K, D)
    mu, _ = model(
        Batch(
            data.t[rows.unsqueeze(1), index].unsqueeze(-1),
            obs_y,
            torch.ones_like(obs_y),
            torch.ones(J, len(condition_at), device=data.device),
            data.t.unsqueeze(-1),
            data.params,
            data.image_at(rows, index[:, 0]),
        )
    )
    valid = (torch.arange(L, device=data.device).unsqueeze(0) < data.lengths.unsqueeze(1)).unsqueeze(-1)
    std = torch.as_tensor(spec.norm.sm_std, device=data.device)
    err = ((mu - data.sm).abs() * std * valid).sum() / (valid.sum() * mu.shape[-1])
    model.train(was_training)
    return float(err)


@torch.no_grad()
def _log_validation_figure(loggers, step: int, model: CNMP, data: DemoTensors, spec: ModelSpec) -> None:
    """The first validation demo and its prediction from its first point, in the user's units."""
    import matplotlib.pyplot as plt

    from cnmp_cli.plot import validation_figure

    was_training = model.training
    model.eval()
    n = int(data.lengths[0])
    t = data.t[:1, :n]
    first = torch.zeros(1, dtype=torch.long, device=data.device)
    mu, sigma = model(
        Batch(
            t[:, :1].unsqueeze(-1),
            data.sm[:1, :1],
            torch.ones_like(data.sm[:1, :1]),
            torch.ones(1, 1, device=data.device),
            t.unsqueeze(-1),
            data.params[:1] if data.params is not None else None,
            data.image_at(first, first),
        )
    )
    model.train(was_training)
    phase = t[0].cpu().numpy()
    gamma = data.params[0].cpu().numpy() if data.params is not None else None
    mean, std = spec.norm.sm_back(mu[0].cpu().numpy(), sigma[0].cpu().numpy(), phase, gamma)
    truth, _ = spec.norm.sm_back(data.sm[0, :n].cpu().numpy(), np.zeros(1, dtype=np.float32), phase, gamma)
    labels = [c.name if c.dim == 1 else f"{c.name}[{i}]" for c in spec.sm_channels for i in range(c.dim)]
    fig = validation_figure(t[0].cpu().numpy(), truth, mean, std, labels)
    loggers.figure(step, "validation", fig)
    plt.close(fig)


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped training at a step boundary; ``last`` holds that step. ``exit_code`` is
    128 + the signal's number (130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, run_dir: Path, step: int, signum: int = signal.SIGINT) -> None:
        super().__init__(f"interrupted at step {step}; continue with: cnmp train trainer.resume={run_dir}")
        self.run_dir, self.step, self.exit_code = run_dir, step, 128 + int(signum)


class _StopRequest:
    """Turns SIGINT/SIGTERM into a flag the loop checks between steps, so no step is cut in half."""

    requested = False
    signum = signal.SIGINT

    def __enter__(self) -> _StopRequest:
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._request)
        return self

    def _request(self, signum, frame) -> None:
        self.requested, self.signum = True, signum

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def learning_rate(tr: TrainerConfig, step: int) -> float:
    """The learning rate of ``step`` (1-based): constant, or cosine decay from ``lr`` to ``lr_min``."""
    if tr.lr_schedule == "constant":
        return tr.lr
    progress = (step - 1) / max(tr.steps - 1, 1)
    return tr.lr_min + 0.5 * (tr.lr - tr.lr_min) * (1 + math.cos(math.pi * progress))


@dataclass
class Distributed:
    """This process's place in a ``torchrun`` job (rank 0 of 1 when run alone)."""

    rank: int = 0
    world: int = 1

    @staticmethod
    def from_env(device: torch.device) -> Distributed:
        """Join the process group that torchrun's environment describes: gloo on CPU, nccl on GPU."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world == 1:
            return Distributed()
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return Distributed(dist.get_rank(), world)

    @property
    def main(self) -> bool:
        return self.rank == 0

    def any(self, flag: bool) -> bool:
        """Whether ``flag`` is set on any rank (so that all stop at the same step)."""
        if self.world == 1:
            return flag
        import torch.distributed as dist

        value = torch.tensor([int(flag)])
        dist.all_reduce(value)
        return bool(value.item())

    def mean(self, value: float) -> float:
        if self.world == 1:
            return value
        import torch.distributed as dist

        t = torch.tensor([float(value)], dtype=torch.float64)
        dist.all_reduce(t)
        return float(t.item()) / self.world

    def close(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise CnmpError("trainer.device=cuda: no CUDA device is available here, expected cpu or auto")
    return torch.device(name)


def check_fits_memory(config: CNMPConfig, tr: TrainerConfig) -> None:
    """One error line when a network of ``config`` could not be trained in this machine's memory, found
    before anything is allocated: its weights, gradients and Adam's two moments, and a batch's activations
    (about three float32 of every hidden unit, for each observation and target of each sample)."""
    count = sum(math.prod(shape) for shape in parameter_shapes(config).values())
    units = config.hidden * (config.encoder_layers + config.query_layers) + config.latent
    batch = 4 * 3 * tr.batch_size * (tr.n_max + tr.n_targets) * units
    need, have = 4 * 4 * count + batch, os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > have:
        what = "parameters" if 16 * count > batch else "activations per batch"
        raise CnmpError(
            f"model.hidden={config.hidden}, model.latent={config.latent}, "
            f"trainer.batch_size={tr.batch_size}: the network would have {count:.3g} parameters "
            f"({need / 2**30:.3g} GiB to train, mostly {what}), more than this machine's "
            f"{have / 2**30:.3g} GiB of memory"
        )


RESUMABLE = (
    "trainer.steps",
    "trainer.val_every",
    "trainer.checkpoint_every",
    "trainer.device",
    "trainer.loggers",
)


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _resume_config(run: str, overrides: list[str]) -> tuple[Config, dict, Path, list[str]]:
    """The saved config with the resume's overrides: only ``RESUMABLE`` keys may change (the steps only
    upwards); anything else would train another model than the run holds, and is one clear error."""
    run_dir = Path(run)
    saved = run_dir / run_folder.CONFIG
    if not saved.exists() or not (run_dir / f"{run_folder.LAST}.json").exists():
        raise CnmpError(
            f"trainer.resume={run}: no {saved} and last checkpoint, expected a run folder made by cnmp train"
        )
    raw = run_folder.read_config(saved)
    rest = [o for o in overrides if not o.lstrip("+").startswith("trainer.resume=")]
    for given in (override_value(o) for o in rest if o.startswith("data=")):  # data=: the run's own file only
        if not _same_file(given, raw["task"]["dataset"]):
            raise CnmpError(
                f"trainer.resume={run}: data={given} is not the run's file {raw['task']['dataset']} "
                "(a resumed run trains on the data it started with); start a new run instead"
            )
    cfg, merged = merge_overrides(
        raw, [o for o in rest if not o.startswith("data=")], f"{saved} with overrides"
    )
    before, after = _flat(raw), _flat(merged)
    for key in sorted(set(before) | set(after)):
        old, new = before.get(key), after.get(key)
        if old == new or key in ("trainer.resume", "run_dir"):  # the run's folder is the resumed one
            continue
        if key not in RESUMABLE:
            raise CnmpError(
                f"trainer.resume={run}: {key} was {old!r}, cannot become {new!r} on resume "
                f"(a resume may change {', '.join(RESUMABLE)}); start a new run instead"
            )
        if key == "trainer.steps" and new < old:
            raise CnmpError(
                f"trainer.resume={run}: trainer.steps={new} is below the run's {old}, expected >= {old}"
            )
    return cfg, raw, run_dir, rest


def _same_file(a: str, b: str) -> bool:
    """Whether paths ``a`` and ``b`` name one existing file (however each is written)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # either is missing
        return False


def _resume_info(info: dict, where: Path, steps: int) -> tuple[int, float, int, float]:
    """(step, best val_mae, its step, elapsed s) of a ``last`` checkpoint, each checked."""
    try:
        start, best_step = info["step"], info["best_step"]
        best, elapsed = float(info["best_val_mae"]), float(info["elapsed_s"])
        float(info.get("window_loss", 0.0)), int(info.get("window_steps", 0))
    except (KeyError, TypeError, ValueError) as exc:
        raise CnmpError(f"{where}: info is not the training state cnmp train writes ({exc!r})") from None
    if type(start) is not int or type(best_step) is not int or not 0 <= best_step <= start <= steps:
        raise CnmpError(f"{where}: info.step {start!r} (best {best_step!r}), expected steps in [0, {steps}]")
    return start, best, best_step, elapsed


VALID_SPLIT = "valid_split.json"  # the demos held out for validation when the file names none


def _splits(demos: DemoSet, seed: int, run_dir: Path | None, log) -> tuple[list, list]:
    """Training and validation demos: the file's masks; with no ``/mask/valid`` at all, a seeded tenth of
    the demos (at least one) held out and its names kept in the run folder (reused on resume); with an
    empty one (recorded with --n-valid 0), the training demos, as the notice says. The demos of
    ``/mask/test`` are neither."""
    test = set(demos.masks.get("test", []))
    if test:
        log(
            f"note: {demos.path} holds {len(test)} test demos (/mask/test); they are neither trained nor "
            "validated on"
        )
    usable = [d for d in demos.demos if d.name not in test]
    if "train" in demos.masks and not demos.masks["train"] and usable:  # (a file of test demos: below)
        raise CnmpError(f"{demos.path}: /mask/train is empty, expected the demos to train on")
    if "valid" in demos.masks:
        valid = [d for d in demos.split("valid") if d.name not in test]
        train_demos = [d for d in demos.split("train") or demos.demos if d.name not in test]
        if not train_demos:
            raise CnmpError(f"{demos.path}: holds no training demos (only test ones)")
        if not valid:
            log(f"note: {demos.path} has no validation demos; the training demos pick the best checkpoint")
        return train_demos, valid or train_demos
    pool = [d for d in demos.split("train") if d.name not in test]
    if not pool:
        raise CnmpError(f"{demos.path}: holds no training demos (only test ones)")
    file = run_dir / VALID_SPLIT if run_dir is not None else None
    if file is not None and file.exists():
        try:
            names = set(json.loads(read_text(file, "the demo names cnmp train holds out")))
        except (json.JSONDecodeError, TypeError, RecursionError) as exc:
            raise CnmpError(f"{file}: not the list of demo names cnmp train writes ({exc})") from None
    else:
        if len(pool) < 2:
            log(f"note: {demos.path} has one demo and no /mask/valid; it is trained and validated on")
            return pool, pool
        count = max(1, len(pool) // 10)
        names = {pool[i].name for i in np.random.default_rng(seed).choice(len(pool), count, replace=False)}
        if file is not None:
            file.write_text(json.dumps(sorted(names)))
        log(f"note: {demos.path} has no /mask/valid; {len(names)} demos held out for validation ({file})")
    return [d for d in pool if d.name not in names], [d for d in usable if d.name in names]


def training_batch(data: DemoTensors, gen: torch.Generator, tr: TrainerConfig) -> Batch:
    """One training step's batch under the trainer settings ``tr``: ``batch_size`` samples, each n in
    [n_min, n_max] observations and ``n_targets`` targets (with its channel subsets and noise)."""
    return data.sample(
        gen,
        tr.batch_size,
        tr.n_max,
        tr.n_targets,
        tr.channel_subset_prob,
        tr.n_min,
        tr.obs_noise,
        tr.bend_noise,
        bend_nearest=tr.bend_nearest,
        bend_width=tr.bend_width,
    )


def optimization_step(
    net: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: Batch, tr: TrainerConfig
) -> torch.Tensor:
    """One update of ``net`` on ``batch``: its β-NLL, backward, gradient clip (``trainer.grad_clip``) and
    optimizer step. Returns the loss, detached (a scalar tensor, not synced to the host)."""
    loss = gaussian_nll(*net(batch), batch.target_y, tr.beta_nll)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if tr.grad_clip:
        torch.nn.utils.clip_grad_norm_(net.parameters(), tr.grad_clip)
    optimizer.step()
    return loss.detach()


def make_optimizer(model: torch.nn.Module, tr, fused: bool | None = None) -> torch.optim.Optimizer:
    """Adam, or AdamW with ``trainer.weight_decay`` > 0 (the learning rate is set per step).

    ``fused`` (default: on CPU and CUDA) runs one kernel over all parameters: the per-tensor update up to
    floating-point order, faster (``cnmp bench training`` times a step with each). A resumed run keeps the
    Adam it started with: loading its state restores that choice."""
    if fused is None:
        fused = next(model.parameters()).device.type in ("cpu", "cuda")
    if tr.weight_decay:
        return torch.optim.AdamW(model.parameters(), lr=tr.lr, weight_decay=tr.weight_decay, fused=fused)
    return torch.optim.Adam(model.parameters(), lr=tr.lr, fused=fused)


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
        cfg, raw, resume_dir, overrides = _resume_config(cfg.trainer.resume, overrides)
    tr = cfg.trainer
    kinds = check_kinds(tr.loggers)  # an unknown or missing logger fails before any folder exists
    device = _device(tr.device)
    if device.type == "cuda" and "LOCAL_RANK" in os.environ:  # torchrun: one GPU per local rank
        device = torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    dist = Distributed.from_env(device)
    if tr.batch_size % dist.world:
        raise CnmpError(
            f"trainer.batch_size={tr.batch_size}: not divisible by the {dist.world} processes, "
            "expected a multiple of --nproc"
        )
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
    torch.manual_seed(tr.seed)
    gen = torch.Generator(device=device).manual_seed(tr.seed)

    if resume_dir is None:
        run_dir, made = run_folder.new_run_dir(cfg.run_dir, cfg.task.name) if dist.main else (None, None)
        try:  # a failure before the first checkpoint leaves no folder behind
            train_demos, valid_demos = _splits(demos, tr.seed, run_dir, log if dist.main else lambda m: None)
            spec = build_spec(demos, cfg, train_demos)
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
        start, best, best_step, elapsed0 = 0, float("inf"), 0, 0.0
        optimizer = make_optimizer(model, tr)
    else:
        run_dir = resume_dir
        model, spec, info, state = load_checkpoint(run_dir / run_folder.LAST, device=str(device))
        where = run_dir / f"{run_folder.LAST}.json"
        start, best, best_step, elapsed0 = _resume_info(info, where, tr.steps)
        model.train()
        optimizer = make_optimizer(model, tr)
        try:
            optimizer.load_state_dict(state["optimizer"])
            gen.set_state(state["generator"].cpu())
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            raise CnmpError(f"{where}: its optimizer or generator state does not fit ({exc})") from None
        train_demos, valid_demos = _splits(demos, tr.seed, run_dir, lambda m: None)
        train_data = DemoTensors(train_demos, spec, device)
        valid_data = DemoTensors(valid_demos, spec, device)
        if dist.main:  # config.yaml stays as the run was started; overrides.yaml records the resume
            history = run_folder.overrides_history(run_dir)  # both read and checked before either is written
            rows = run_folder.metrics_rows(run_dir / run_folder.METRICS, start)
            run_folder.record_overrides(run_dir, start, overrides, history)
            run_folder.write_metrics(run_dir / run_folder.METRICS, rows)
    net = model
    if dist.world > 1:  # every rank draws the same global batch and trains on its slice of it
        net = torch.nn.parallel.DistributedDataParallel(model)
    share = slice(dist.rank * tr.batch_size // dist.world, (dist.rank + 1) * tr.batch_size // dist.world)
    t0 = time.perf_counter()
    model.train()

    def save_last(step: int) -> None:
        if not dist.main:
            return
        info = {
            "step": step,
            "best_val_mae": best,
            "best_step": best_step,
            "elapsed_s": elapsed0 + time.perf_counter() - t0,
            # the loss summed since the last validation, and over how many steps: a resumed run logs that
            # window's mean as an uninterrupted one does
            "window_loss": float(running),
            "window_steps": count,
        }
        save_checkpoint(
            run_dir / run_folder.LAST,
            model,
            spec,
            info,
            {"optimizer": optimizer.state_dict(), "generator": gen.get_state()},
        )

    metrics = run_folder.MetricsLog(run_dir / run_folder.METRICS if dist.main else None)
    running, count, val = 0.0, 0, float("nan")
    if resume_dir is not None:
        running, count = float(info.get("window_loss", 0.0)), int(info.get("window_steps", 0))
    try:
        loggers = RunLoggers(
            run_dir if dist.main else None,
            kinds,
            raw,
            run_name=f"{cfg.task.name}/{run_dir.name}" if dist.main else "",
            resume_step=start if resume_dir is not None else None,
        )
        with metrics, loggers, _StopRequest() as stop:
            for step in range(start + 1, tr.steps + 1):
                for group in optimizer.param_groups:
                    group["lr"] = learning_rate(tr, step)
                batch = training_batch(train_data, gen, tr).rows(share)
                loss = optimization_step(net, optimizer, batch, tr)
                running += loss  # no device sync per step; read at validation
                count += 1
                if step % tr.val_every == 0 or step == tr.steps:
                    val = validation_mae(model, valid_data, spec, tr.val_condition_at)
                    running = dist.mean(float(running))
                    if not np.isfinite(val) or not np.isfinite(running):
                        raise CnmpError(
                            f"training diverged at step {step} (loss {running / count}); "
                            "lower trainer.lr or raise model.sigma_min"
                        )
                    elapsed = elapsed0 + time.perf_counter() - t0
                    metrics.write(step, running / count, val, elapsed)
                    loggers.metrics(
                        step,
                        {
                            "loss": running / count,
                            "val_mae": val,
                            "lr": learning_rate(tr, step),
                            "elapsed_s": elapsed,
                        },
                    )
                    if loggers.draws:
                        _log_validation_figure(loggers, step, model, valid_data, spec)
                    if val < best:
                        best, best_step = val, step
                        if dist.main:
                            save_checkpoint(
                                run_dir / run_folder.BEST,
                                model,
                                spec,
                                {"step": step, "val_mae": val, "run_dir": str(run_dir)},
                            )
                    running, count = 0.0, 0
                if step % tr.checkpoint_every == 0 or step == tr.steps:
                    save_last(step)
                if on_progress and (step % 50 == 0 or step == tr.steps):
                    on_progress(step, tr.steps, loss.item(), val)
                if dist.any(stop.requested):
                    save_last(step)
                    raise TrainingInterrupted(run_dir, step, stop.signum)
            if dist.main:
                loggers.artifact(run_dir / run_folder.BEST)
                loggers.artifact(run_dir / run_folder.LAST)
    finally:
        dist.close()
    return TrainResult(run_dir, best, best_step, tr.steps, elapsed0 + time.perf_counter() - t0)
