"""One training step: its batch, its learning rate, the optimizer and the update."""

from __future__ import annotations

import math

import torch

from cnmp_cli.batching import DemoTensors
from cnmp_cli.config import TrainerConfig
from cnmp_cli.model.cnmp import Batch
from cnmp_cli.model.losses import expert_loss, gaussian_nll


def learning_rate(tr: TrainerConfig, step: int) -> float:
    """The learning rate of ``step`` (1-based): constant, or cosine decay from ``lr`` to ``lr_min``."""
    if tr.lr_schedule == "constant":
        return tr.lr
    progress = (step - 1) / max(tr.steps - 1, 1)
    return tr.lr_min + 0.5 * (tr.lr - tr.lr_min) * (1 + math.cos(math.pi * progress))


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
    """One update of ``net`` on ``batch``: its β-NLL (with experts, the CNEP loss ``expert_loss``), backward,
    gradient clip (``trainer.grad_clip``) and optimizer step. Returns the loss, detached (a scalar tensor,
    not synced to the host)."""
    if getattr(net, "module", net).config.experts == 1:  # (net may be a DistributedDataParallel)
        loss = gaussian_nll(*net(batch), batch.target_y, tr.beta_nll)
    else:
        mu, sigma, log_probs = net(batch, experts=True)
        weights = tr.gate_batch_entropy, tr.gate_sample_entropy
        loss = expert_loss(mu, sigma, log_probs, batch.target_y, tr.beta_nll, *weights, tr.expert_loss)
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
