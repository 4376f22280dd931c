"""The CNMP network (thesis ch. 5-6) in a batched, masked form: encoder, aggregation, query network.

Shapes: B samples, n observation slots, m query times, D sensorimotor (SM) dims, P task parameters.
Everything is in normalized units; ``cnmp_cli.predict.Predictor`` maps to and from the user's units.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class CNMPConfig:
    """The architecture, stored with every checkpoint."""

    sm_dim: int
    param_dim: int = 0
    image_shape: tuple[int, ...] | None = None  # (H, W) or (H, W, C) of the one image channel
    hidden: int = 128
    encoder_layers: int = 2
    query_layers: int = 2
    latent: int = 128
    sigma_min: float = 1e-3
    sigma_lw: float | None = None  # None: the plain mean; else the width of locally weighted aggregation
    conv_channels: list[int] = field(default_factory=lambda: [8, 16, 32, 64])
    image_features: int = 32

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(data: dict) -> CNMPConfig:
        data = dict(data)
        if data.get("image_shape") is not None:
            data["image_shape"] = tuple(data["image_shape"])
        return CNMPConfig(**data)


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of ``sizes`` with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class ImageEncoder(nn.Module):
    """§7.2: conv layers (8/16/32/64 channels), each followed by 2x2 max-pooling, then a linear map.

    (B, H, W[, C]) uint8 -> (B, image_features).
    """

    def __init__(self, image_shape: tuple[int, ...], channels: list[int], features: int) -> None:
        super().__init__()
        in_channels = image_shape[2] if len(image_shape) == 3 else 1
        convs: list[nn.Module] = []
        for out_channels in channels:
            convs += [nn.Conv2d(in_channels, out_channels, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            in_channels = out_channels
        self.convs = nn.Sequential(*convs)
        h, w = image_shape[0] >> len(channels), image_shape[1] >> len(channels)
        if h < 1 or w < 1:
            raise ValueError(f"image {image_shape[:2]} is too small for {len(channels)} pooling layers")
        self.head = nn.Linear(in_channels * h * w, features)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.float() / 255.0
        x = x.unsqueeze(1) if x.dim() == 3 else x.permute(0, 3, 1, 2)
        return self.head(self.convs(x).flatten(1))


class CNMP(nn.Module):
    """Encoder E, (locally weighted) masked mean aggregation, query network Q.

    E: (t, SM * dim_mask, dim_mask, context) -> r_i;  r = weighted mean of r_i over the valid slots;
    Q: (t_q, r, context) -> mu, sigma per SM dim, sigma = sigma_min + softplus(.).
    The context is the task parameters gamma and the image features, shared by E and Q.
    """

    def __init__(self, config: CNMPConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.image_encoder = (
            ImageEncoder(c.image_shape, c.conv_channels, c.image_features) if c.image_shape else None
        )
        self.context_dim = c.param_dim + (c.image_features if c.image_shape else 0)
        self.encoder = mlp([1 + 2 * c.sm_dim + self.context_dim] + [c.hidden] * c.encoder_layers + [c.latent])
        self.query = mlp([1 + c.latent + self.context_dim] + [c.hidden] * c.query_layers + [2 * c.sm_dim])

    def context(self, batch: int, params: torch.Tensor | None, image: torch.Tensor | None) -> torch.Tensor:
        """gamma (B, P) and image (B, H, W[, C]) -> context (B, P + image_features)."""
        parts = []
        if self.config.param_dim:
            parts.append(params)
        if self.image_encoder is not None:
            parts.append(self.image_encoder(image))
        if not parts:
            return torch.zeros(batch, 0, device=self.query[0].weight.device)
        return torch.cat(parts, dim=-1)

    def encode(
        self, obs_t: torch.Tensor, obs_y: torch.Tensor, obs_dim_mask: torch.Tensor, context: torch.Tensor
    ) -> torch.Tensor:
        """obs_t (B, n, 1), obs_y and obs_dim_mask (B, n, D), context (B, C) -> r_i (B, n, latent)."""
        n = obs_t.shape[1]
        ctx = context.unsqueeze(1).expand(-1, n, -1)
        return self.encoder(torch.cat([obs_t, obs_y * obs_dim_mask, obs_dim_mask, ctx], dim=-1))

    def aggregate(
        self,
        r_i: torch.Tensor,
        obs_t: torch.Tensor,
        obs_mask: torch.Tensor,
        query_t: torch.Tensor,
        sigma_lw: float | None = None,
    ) -> torch.Tensor:
        """Masked mean of r_i (B, n, latent) over the valid slots obs_mask (B, n); r = 0 for a sample
        without any (a prediction from the context, gamma and image, alone).

        With ``sigma_lw`` the weights are normalized Gaussians of (t_i - t_q) (§7.6), one r per query:
        returns (B, m, latent); without it, (B, 1, latent).
        """
        log_w = torch.where(obs_mask.bool(), 0.0, -math.inf).unsqueeze(1)  # (B, 1, n)
        if sigma_lw is not None:
            dt = query_t - obs_t.transpose(1, 2)  # (B, m, n)
            log_w = log_w - 0.5 * (dt / sigma_lw) ** 2
        weights = torch.softmax(log_w, dim=-1).nan_to_num(0.0)  # no valid slot at all: r = 0
        return weights @ r_i

    def decode(self, query_t: torch.Tensor, r: torch.Tensor, context: torch.Tensor):
        """query_t (B, m, 1), r (B, m or 1, latent), context (B, C) -> mu, sigma (B, m, D)."""
        m = query_t.shape[1]
        ctx = context.unsqueeze(1).expand(-1, m, -1)
        out = self.query(torch.cat([query_t, r.expand(-1, m, -1), ctx], dim=-1))
        mu, raw_sigma = out.chunk(2, dim=-1)
        return mu, self.config.sigma_min + F.softplus(raw_sigma)

    def forward(
        self,
        obs_t,
        obs_y,
        obs_dim_mask,
        obs_mask,
        query_t,
        params=None,
        image=None,
        sigma_lw: float | None = None,
    ):
        """Predict mu, sigma (B, m, D) at query_t (B, m, 1) from the observations (see ``encode``).

        ``sigma_lw`` overrides the configured aggregation width for this call (query-time change, §7.6).
        """
        context = self.context(obs_t.shape[0], params, image)
        r_i = self.encode(obs_t, obs_y, obs_dim_mask, context)
        width = self.config.sigma_lw if sigma_lw is None else sigma_lw
        r = self.aggregate(r_i, obs_t, obs_mask, query_t, width)
        return self.decode(query_t, r, context)


def gaussian_nll(
    mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor, beta: float = 0.0
) -> torch.Tensor:
    """Mean negative log-likelihood of target under N(mu, sigma^2), all (B, m, D) (thesis Eq. 5.1).

    ``beta`` > 0 weights each term by sigma^(2 beta) (without its gradient), the beta-NLL of Seitzer et al.
    (2022): plain NLL (beta = 0) learns slowly where it predicts a large sigma, so hard segments of a
    trajectory stay underfit; beta = 0.5 balances that, beta = 1 gives mean-squared-error gradients for mu.
    """
    nll = torch.log(sigma) + 0.5 * ((target - mu) / sigma) ** 2 + 0.5 * math.log(2 * math.pi)
    if beta:
        nll = nll * sigma.detach() ** (2 * beta)
    return nll.mean()
