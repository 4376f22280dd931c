"""``cnmp export``: a trained CNMP as a ``torch.export`` program (.pt2: ``torch.export.load(path).module()``,
or AOTInductor / ExecuTorch for C++ and devices) or as ONNX (.onnx: onnxruntime or any ONNX runtime), for
use outside this package's training stack. Batch, observation and query counts are dynamic.

The exported module takes and returns network units (B samples, n observations, m queries, D SM dims):
``(obs_t (B, n, 1), obs_y (B, n, D), obs_dim_mask (B, n, D), obs_mask (B, n), query_t (B, m, 1)
[, params (B, P)] [, image (B, H, W[, C]) uint8]) -> (mu, sigma) (B, m, D)``; the JSON written beside it
holds the channels and the per-dim mean and std that map to and from the user's units: y = mu * sm_std +
sm_mean, and, for a model with a ``trend_coef`` (K, 1 + P, D) (``model.param_trend`` with task parameters,
or ``model.prior`` 'mean' or 'shifted', P = 0 without them), plus [1, gamma_net] @
trend_coef interpolated linearly at the query's phase between the knots linspace(0, 1, K) (the end
knots' values outside [0, 1]), with gamma_net = (gamma - param_mean) / param_std
(``cnmp_cli.model.normalizer.Normalizer``); observations are mapped the other way. A model of K > 1
experts also returns every expert's ``expert_mu``, ``expert_sigma`` (B, K, m, D) and the gate's
``expert_probs`` (B, K); ``mu``, ``sigma`` are the most probable expert's.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from cnmp_cli.errors import CnmpError
from cnmp_cli.model.cnmp import CNMP, Batch
from cnmp_cli.model.spec import ModelSpec


class _Forward(torch.nn.Module):
    """The CNMP's forward with the optional inputs it needs as positional arguments."""

    def __init__(self, model: CNMP) -> None:
        super().__init__()
        self.model = model

    def forward(self, obs_t, obs_y, obs_dim_mask, obs_mask, query_t, params=None, image=None):
        batch = Batch(obs_t, obs_y, obs_dim_mask, obs_mask, query_t, params, image)
        if self.model.config.experts == 1:
            return self.model(batch)
        expert_mu, expert_sigma, log_probs = self.model(batch, experts=True)  # (B, K, m, D), (B, K)
        chosen = log_probs.argmax(-1)[:, None, None, None].expand(-1, 1, *expert_mu.shape[2:])
        mu, sigma = (torch.gather(x, 1, chosen)[:, 0] for x in (expert_mu, expert_sigma))
        return mu, sigma, expert_mu, expert_sigma, log_probs.exp()


def output_names(model: CNMP) -> list[str]:
    """The exported program's outputs, in order."""
    names = ["mu", "sigma"]
    return names if model.config.experts == 1 else names + ["expert_mu", "expert_sigma", "expert_probs"]


def example_inputs(model: CNMP, batch: int = 1, n: int = 3, m: int = 5) -> tuple[torch.Tensor, ...]:
    c = model.config
    inputs = [
        torch.rand(batch, n, 1),
        torch.randn(batch, n, c.sm_dim),
        torch.ones(batch, n, c.sm_dim),
        torch.ones(batch, n),
        torch.rand(batch, m, 1),
    ]
    inputs.append(torch.randn(batch, c.param_dim) if c.param_dim else None)
    if c.image_shape:
        inputs.append(torch.randint(0, 256, (batch, *c.image_shape), dtype=torch.uint8))
    return tuple(inputs)


def input_names(model: CNMP) -> list[str]:
    """The exported program's inputs, in order."""
    names = ["obs_t", "obs_y", "obs_dim_mask", "obs_mask", "query_t", "params"]
    return names + ["image"] if model.config.image_shape else names


def check_export_path(out: Path) -> None:
    """A path ``export_program`` can write: a .pt2 or .onnx file name, not a folder."""
    if out.suffix not in (".pt2", ".onnx"):
        raise CnmpError(f"--out {out}: expected a .pt2 (torch.export) or .onnx file")
    if out.is_dir():
        raise CnmpError(f"--out {out}: is a folder, expected a .pt2 or .onnx file name")


def export_program(model: CNMP, spec: ModelSpec, out: str | Path) -> Path:
    """Export ``model`` to ``out`` (.pt2 or .onnx) and write ``out`` with suffix .json beside it (the
    inputs, the channels and the normalization ``spec`` holds)."""
    import warnings

    from torch.export import Dim, export, save

    model = model.eval()
    out = Path(out)
    check_export_path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    inputs = example_inputs(model, batch=2, n=3, m=5)
    batch, n, m = Dim("batch"), Dim("n_obs"), Dim("n_query")
    shapes = [{0: batch, 1: n}] * 4 + [{0: batch, 1: m}, {0: batch} if model.config.param_dim else None]
    if model.config.image_shape:
        shapes.append({0: batch})
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporters' notes on merged dims and deprecations
        if out.suffix == ".onnx":
            import logging

            logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # its notes on skipped torchvision ops
            names = input_names(model)
            kept = [name for name, x in zip(names, inputs, strict=True) if x is not None]
            torch.onnx.export(
                _Forward(model),
                inputs,
                str(out),
                dynamo=True,
                dynamic_shapes=tuple(shapes),
                input_names=kept,
                output_names=output_names(model),
                verbose=False,
            )
        else:
            save(export(_Forward(model), inputs, dynamic_shapes=tuple(shapes)), str(out))
    meta = {
        "format": "cnmp-export",
        "inputs": [name for name, x in zip(input_names(model), inputs, strict=True) if x is not None],
        "outputs": output_names(model),
        "sm_channels": [c.to_json() for c in spec.sm_channels],
        **spec.norm.to_json(),
        "config": model.config.to_json(),
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return out
