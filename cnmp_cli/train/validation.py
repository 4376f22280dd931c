"""Validation during training: the whole-trajectory error that picks the best checkpoint, and the figure
the loggers draw."""

from __future__ import annotations

import numpy as np
import torch

from cnmp_cli.batching import DemoTensors
from cnmp_cli.data.format import sample_index
from cnmp_cli.model.cnmp import CNMP, Batch
from cnmp_cli.model.spec import ModelSpec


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
def log_validation_figure(loggers, step: int, model: CNMP, data: DemoTensors, spec: ModelSpec) -> None:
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
