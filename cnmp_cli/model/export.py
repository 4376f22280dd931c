"""``cnmp export``: a trained CNMP as TorchScript, for use outside this package (libtorch, C++).

The exported module takes and returns network units (B samples, n observations, m queries, D SM dims):
``(obs_t (B, n, 1), obs_y (B, n, D), obs_dim_mask (B, n, D), obs_mask (B, n), query_t (B, m, 1)
[, params (B, P)] [, image (B, H, W[, C]) uint8]) -> (mu, sigma) (B, m, D)``; the JSON written beside it
holds the channels and the per-dim mean and std that map to and from the user's units.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from cnmp_cli.model.cnmp import CNMP
from cnmp_cli.predict import Predictor


class _Forward(torch.nn.Module):
    """The CNMP's forward with the optional inputs it needs as positional arguments."""

    def __init__(self, model: CNMP) -> None:
        super().__init__()
        self.model = model

    def forward(self, obs_t, obs_y, obs_dim_mask, obs_mask, query_t, *extra):
        c = self.model.config
        params = extra[0] if c.param_dim else None
        image = extra[-1] if c.image_shape else None
        return self.model(obs_t, obs_y, obs_dim_mask, obs_mask, query_t, params, image)


def example_inputs(model: CNMP, batch: int = 1, n: int = 3, m: int = 5) -> tuple[torch.Tensor, ...]:
    c = model.config
    inputs = [
        torch.rand(batch, n, 1),
        torch.randn(batch, n, c.sm_dim),
        torch.ones(batch, n, c.sm_dim),
        torch.ones(batch, n),
        torch.rand(batch, m, 1),
    ]
    if c.param_dim:
        inputs.append(torch.randn(batch, c.param_dim))
    if c.image_shape:
        inputs.append(torch.randint(0, 256, (batch, *c.image_shape), dtype=torch.uint8))
    return tuple(inputs)


def export_torchscript(run: str | Path, out: str | Path) -> Path:
    """Trace the best model of ``run`` to ``out`` (.pt) and write ``out`` with suffix .json beside it."""
    predictor = Predictor.load(run)
    model = predictor.model.eval()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        traced = torch.jit.trace(_Forward(model), example_inputs(model))
    traced.save(str(out))
    spec = predictor.spec
    meta = {
        "inputs": "obs_t, obs_y, obs_dim_mask, obs_mask, query_t"
        + (", params" if model.config.param_dim else "")
        + (", image" if model.config.image_shape else ""),
        "sm_channels": [c.to_json() for c in spec.sm_channels],
        "sm_mean": spec.sm_mean.tolist(),
        "sm_std": spec.sm_std.tolist(),
        "param_mean": spec.param_mean.tolist(),
        "param_std": spec.param_std.tolist(),
        "config": model.config.to_json(),
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return out
