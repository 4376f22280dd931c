"""The CNMP network (thesis ch. 5-6) in a batched, masked form: encoder, aggregation, query network.

Shapes: B samples, n observation slots, m query times, D sensorimotor (SM) dims, P task parameters.
Everything is in normalized units; ``cnmp_cli.predict.Predictor`` maps to and from the user's units.
This file owns every fact about the layers: the frozen inference path reads them from ``frozen_layout``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

MAX_WIDTH = 1 << 24  # no layer wider (a bound that keeps sizes inside int64; memory is checked apart)
MAX_LAYERS = 1000


class ModelConfig(BaseModel):
    """The architecture's hyperparameters: the ``model`` config group (defaults: the thesis's §7.1 CNMP,
    encoder and query networks of 2 hidden layers, 128 wide), validated here and nowhere else."""

    model_config = ConfigDict(extra="forbid")

    hidden: int = Field(128, strict=True, ge=1, le=MAX_WIDTH, description="width of every hidden layer")
    encoder_layers: int = Field(2, strict=True, ge=1, le=MAX_LAYERS, description="hidden layers of encoder E")
    query_layers: int = Field(2, strict=True, ge=1, le=MAX_LAYERS, description="hidden layers of query net Q")
    latent: int = Field(128, strict=True, ge=1, le=MAX_WIDTH, description="size of the representation r")
    sigma_min: float = Field(1e-3, gt=0, description="floor on the predicted sigma")
    sigma_lw: float | None = Field(
        None, gt=0, description="locally weighted aggregation width (§7.6); null: the plain mean"
    )
    conv_channels: list[int] = Field(
        default_factory=lambda: [8, 16, 32, 64], min_length=1, description="conv layers for images (§7.2)"
    )
    image_features: int = Field(
        32, strict=True, ge=1, le=MAX_WIDTH, description="image features after the conv layers"
    )
    image_head: Literal["flatten", "keypoints"] = Field(
        "flatten",
        description="how the conv maps become image features: 'flatten' (§7.2: every conv layer pooled, the "
        "maps flattened into a linear map) or 'keypoints' (layers pooled only while the map stays at least "
        "8 wide, never the last; each channel of the last gives the expected image position of its "
        "softmax, a spatial soft-argmax, into the linear map)",
    )
    time_init: float = Field(
        10.0,
        ge=0,
        description="std of the first layers' initial weights on t, each unit's kink placed uniformly in "
        "[0, 1]; 0: PyTorch's default (which leaves the fit coarse in t)",
    )
    value_init: float = Field(
        0.0,
        ge=0,
        description="std of the encoder's first-layer initial weights on the observed SM values (normalized "
        "units), each unit's kink moved through a point drawn from N(0, 1) in every dim (approximately: the "
        "other inputs shift it too), so that units can switch sharply with an observed value; 0: PyTorch's "
        "default",
    )
    experts: int = Field(
        1,
        strict=True,
        ge=1,
        le=64,
        description="query networks (experts) over one encoder, and a gate on r that gives each expert's "
        "probability (Conditional Neural Expert Processes, Yildirim & Ugur 2024): the prediction follows the "
        "most probable expert instead of averaging modes; 1: the thesis's CNMP",
    )
    param_trend: bool = Field(
        True,
        strict=True,
        description="with task parameters: the network predicts each SM dim less the per-phase least-squares "
        "fit of the training demos on [1, gamma] (added back to every prediction), so that it extrapolates "
        "in gamma at least linearly and learns only what the fit leaves over; false: the thesis's plain "
        "standardization",
    )
    prior: Literal["none", "mean", "shifted"] = Field(
        "none",
        description="what the network corrects: 'none' (the thesis's plain standardization); 'mean': each "
        "SM dim less the per-phase mean of the training demos (taken from every observation, added back "
        "to every prediction), with task parameters and param_trend the gamma fit instead; 'shifted': that "
        "mean moved to the observations, as the shifted-mean baseline does (per dim, the observed "
        "departures from it interpolated linearly in phase, held before the first, falling to 0 at t = 1 "
        "unless observed there), added to the predicted mean, so that the network learns only what the "
        "shifted mean leaves over",
    )
    start_at_prior: bool = Field(
        False,
        strict=True,
        description="with a prior: the query network's mean outputs start at 0, so that the untrained "
        "network predicts the prior itself; training validates it before the first step, and keeps it "
        "where no trained step beats it on validation (trainer.patience waits on the trained steps "
        "alone); false: PyTorch's default initialization",
    )


class CNMPConfig(ModelConfig):
    """The architecture stored with every checkpoint: the hyperparameters and what the data decides."""

    sm_dim: int = Field(ge=1, description="SM dims D the network predicts")
    param_dim: int = Field(0, ge=0, description="task parameters P")
    image_shape: tuple[int, ...] | None = Field(None, description="(H, W) or (H, W, C) of the image channel")

    def to_json(self) -> dict:
        return self.model_dump(mode="json")

    @staticmethod
    def from_json(data: dict) -> CNMPConfig:
        """A stored architecture; one saved before ``param_trend`` existed was trained without it."""
        return CNMPConfig.model_validate({"param_trend": False, **data})


@dataclass
class Batch:
    """The network's input, in network units: B samples, n observation slots, m query times, D SM dims;
    ``target_y`` only in training."""

    obs_t: torch.Tensor  # (B, n, 1)
    obs_y: torch.Tensor  # (B, n, D)
    obs_dim_mask: torch.Tensor  # (B, n, D) 1 where the dim is observed
    obs_mask: torch.Tensor  # (B, n) 1 for a valid slot
    query_t: torch.Tensor  # (B, m, 1)
    params: torch.Tensor | None = None  # (B, P)
    image: torch.Tensor | None = None  # (B, H, W[, C]) uint8
    target_y: torch.Tensor | None = None  # (B, m, D)

    def rows(self, which: slice) -> Batch:
        """The samples ``which`` of the batch (a process's share of the global batch)."""
        if which == slice(0, self.obs_t.shape[0]):
            return self
        return Batch(*(None if v is None else v[which] for v in vars(self).values()))


@dataclass(frozen=True)
class Dense:
    """One linear layer for the frozen path: ``weight`` (in, out) and ``bias`` (out,) float32, and whether
    a ReLU follows it."""

    weight: np.ndarray
    bias: np.ndarray
    relu: bool


ENCODER_INPUT = ("t", "y * mask", "mask", "context")  # the encoder's input row, in this order


@dataclass(frozen=True)
class FrozenLayout:
    """Every fact the compiled inference path needs about the network, as the network states it.

    E: ``encoder`` over the row ENCODER_INPUT (1 + 2D + C) -> r_i (latent,); r = the mean of the r_i
    (r = 0 without any); Q's first layer is split into its columns for t_q (``query_t`` (H,)), r
    (``query_r`` (latent, H)) and the context (``query_context`` (C, H)) plus ``query_bias`` (H,), then a
    ReLU, then ``query_rest`` -> (2D,) = [mu, pre-sigma]; sigma = ``sigma_min`` + softplus(pre-sigma).
    """

    encoder: list[Dense]
    query_t: np.ndarray
    query_r: np.ndarray
    query_context: np.ndarray
    query_bias: np.ndarray
    query_rest: list[Dense]
    sm_dim: int
    latent: int
    context_dim: int
    sigma_min: float
    encoder_input: tuple[str, ...] = ENCODER_INPUT


def _dense(seq: nn.Sequential, where: str) -> list[Dense]:
    """The Linear layers of ``seq`` with the ReLUs after them; anything else cannot be frozen."""
    layers: list[list] = []
    for module in seq:
        if isinstance(module, nn.Linear):
            layers.append([module, False])
        elif isinstance(module, nn.ReLU) and layers and not layers[-1][1]:
            layers[-1][1] = True
        else:
            raise ValueError(
                f"{where}: the frozen inference path runs Linear layers with ReLU between them, "
                f"not {type(module).__name__}"
            )
    return [
        Dense(
            m.weight.detach().cpu().numpy().T.astype(np.float32).copy(),
            m.bias.detach().cpu().numpy().astype(np.float32).copy(),
            relu,
        )
        for m, relu in layers
    ]


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of ``sizes`` with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def spread_time_kinks(layer: nn.Linear, std: float) -> None:
    """Re-initialize the weights of ``layer`` on its first input, the phase t in [0, 1]: w ~ N(0, std^2),
    and the bias -w u with u ~ U(0, 1), so that each ReLU unit bends at a point spread over [0, 1].

    PyTorch's default (|w| < 1 / sqrt(fan_in)) puts almost every bend outside [0, 1], so that a trajectory
    is first fitted by a few linear pieces and its fast segments take many thousand steps to resolve (the
    spectral bias of coordinate networks, Tancik et al. 2020). Only the initialization changes: the layer
    stays linear in t.
    """
    with torch.no_grad():
        w = torch.randn(layer.out_features) * std
        layer.weight[:, 0] = w
        layer.bias.copy_(-w * torch.rand(layer.out_features))


def spread_value_kinks(layer: nn.Linear, columns: slice, std: float) -> None:
    """Re-initialize the weights of ``layer`` on the inputs ``columns`` (observed values, standardized):
    w ~ N(0, std^2), and the bias shifted by -w u with u ~ N(0, 1) per unit and column, so that each unit's
    kink passes (where the other inputs add nothing) through a point where the values lie. Like
    ``spread_time_kinks``, only the start changes."""
    with torch.no_grad():
        w = torch.randn(layer.out_features, columns.stop - columns.start) * std
        layer.weight[:, columns] = w
        layer.bias.sub_((w * torch.randn_like(w)).sum(1))


class ImageEncoder(nn.Module):
    """§7.2: conv layers (8/16/32/64 channels), each followed by 2x2 max-pooling, then a linear map
    (``head='flatten'``). With ``head='keypoints'`` a layer is pooled only while the map stays at least
    ``KEYPOINT_MAP`` (8) wide and never after the last conv layer (a 32x32 image with 4 layers ends at
    8x8), the last conv layer has no ReLU, and each of its channels gives the (x, y) of its spatial
    softmax over the map (Levine et al. 2016's spatial soft-argmax, in [-1, 1]), which the linear map
    reads instead.

    (B, H, W[, C]) uint8 -> (B, image_features).
    """

    KEYPOINT_MAP = 8

    def __init__(self, image_shape: tuple[int, ...], channels: list[int], features: int, head: str) -> None:
        super().__init__()
        in_channels = image_shape[2] if len(image_shape) == 3 else 1
        h, w = image_shape[0], image_shape[1]
        self.keypoints = head == "keypoints"
        convs: list[nn.Module] = []
        for k, out_channels in enumerate(channels):
            convs.append(nn.Conv2d(in_channels, out_channels, 3, padding=1))
            in_channels = out_channels
            if self.keypoints and k == len(channels) - 1:
                break  # the soft-argmax reads the last conv's raw scores at its full size
            convs.append(nn.ReLU())
            if not self.keypoints or min(h, w) // 2 >= self.KEYPOINT_MAP:
                convs.append(nn.MaxPool2d(2))
                h, w = h // 2, w // 2
        self.convs = nn.Sequential(*convs)
        if h < 1 or w < 1:
            raise ValueError(f"image {image_shape[:2]} is too small for {len(channels)} pooling layers")
        if self.keypoints:
            ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
            self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], dim=1))  # (h*w, 2)
            self.head = nn.Linear(2 * in_channels, features)
        else:
            self.head = nn.Linear(in_channels * h * w, features)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.float() / 255.0
        x = x.unsqueeze(1) if x.dim() == 3 else x.permute(0, 3, 1, 2)
        maps = self.convs(x)
        if self.keypoints:  # (B, K, h, w) -> (B, K, 2): each channel's expected (x, y) under its softmax
            maps = torch.softmax(maps.flatten(2), dim=-1) @ self.grid
        return self.head(maps.flatten(1))


def observed_shift(
    obs_t: torch.Tensor,
    obs_y: torch.Tensor,
    obs_dim_mask: torch.Tensor,
    obs_mask: torch.Tensor,
    query_t: torch.Tensor,
) -> torch.Tensor:
    """The shift of ``prior='shifted'`` at the query times, in network units (where a value is its
    departure from the mean demo): per SM dim, the values observed in it interpolated linearly in phase,
    held before the first observation, and falling to 0 at t = 1 unless one is there (0 for a dim not
    observed at all). obs_t (B, n, 1), obs_y and obs_dim_mask (B, n, D), obs_mask (B, n), query_t
    (B, m, 1) -> (B, m, D)."""
    seen = (obs_dim_mask * obs_mask.unsqueeze(-1)) > 0  # (B, n, D)
    D = obs_y.shape[-1]
    end = obs_t.new_ones(obs_t.shape[0], 1, D)  # the knot (1, 0), after the observed ones
    knot_t = torch.cat([obs_t.expand(-1, -1, D), end], 1).unsqueeze(1)  # (B, 1, n + 1, D)
    knot_y = torch.cat([torch.where(seen, obs_y, 0.0), torch.zeros_like(end)], 1).unsqueeze(1)
    valid = torch.cat([seen, seen.any(1, keepdim=True)], 1).unsqueeze(1)
    q = query_t.unsqueeze(-1)  # (B, m, 1, 1)
    # the nearest knot at or before each query and at or after it (the first one on a tie: an
    # observation at t = 1 before the end knot)
    left = torch.where(valid & (knot_t <= q), knot_t, -math.inf).max(2)
    right = torch.where(valid & (knot_t >= q), -knot_t, -math.inf).max(2)
    y = knot_y.expand(-1, q.shape[1], -1, -1)
    y_left = y.gather(2, left.indices.unsqueeze(2)).squeeze(2)  # (B, m, D)
    y_right = y.gather(2, right.indices.unsqueeze(2)).squeeze(2)
    has_left, has_right = torch.isfinite(left.values), torch.isfinite(right.values)
    t_left = torch.where(has_left, left.values, 0.0)
    t_right = torch.where(has_right, -right.values, 1.0)
    span = t_right - t_left
    between = has_left & has_right & (span > 0)
    w = torch.where(between, (query_t - t_left) / torch.where(between, span, 1.0), 0.0)
    shift = torch.where(has_left, y_left + w * (y_right - y_left), y_right)
    return torch.where(has_left | has_right, shift, 0.0)


class CNMP(nn.Module):
    """Encoder E, (locally weighted) masked mean aggregation, query network Q.

    E: (t, SM * dim_mask, dim_mask, context) -> r_i;  r = weighted mean of r_i over the valid slots;
    Q: (t_q, r, context) -> mu, sigma per SM dim, sigma = sigma_min + softplus(.).
    The context is the task parameters gamma and the image features, shared by E and Q.

    With ``experts`` K > 1 there are K query networks Q_k (``query`` is their ModuleList) and a gate
    G: r (the plain mean) -> softmax over the K experts; ``forward`` predicts with the most probable one,
    ``forward(batch, experts=True)`` returns every expert and the gate's log-probabilities.
    """

    def __init__(self, config: CNMPConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.image_encoder = (
            ImageEncoder(c.image_shape, c.conv_channels, c.image_features, c.image_head)
            if c.image_shape
            else None
        )
        self.context_dim = c.param_dim + (c.image_features if c.image_shape else 0)
        self.encoder = mlp([1 + 2 * c.sm_dim + self.context_dim] + [c.hidden] * c.encoder_layers + [c.latent])
        query_sizes = [1 + c.latent + self.context_dim] + [c.hidden] * c.query_layers + [2 * c.sm_dim]
        if c.experts == 1:
            self.query = mlp(query_sizes)
        else:
            self.query = nn.ModuleList(mlp(query_sizes) for _ in range(c.experts))
            self.gate = nn.Linear(c.latent, c.experts)
        if c.time_init:
            for first in (self.encoder[0], *(q[0] for q in self.query_nets)):
                spread_time_kinks(first, c.time_init)
        if c.value_init:
            spread_value_kinks(self.encoder[0], slice(1, 1 + c.sm_dim), c.value_init)
        if self.starts_at_prior:
            with torch.no_grad():  # the mean half of every last layer: mu = 0, the prior alone
                for q in self.query_nets:
                    q[-1].weight[: c.sm_dim] = 0.0
                    q[-1].bias[: c.sm_dim] = 0.0

    @property
    def starts_at_prior(self) -> bool:
        """Whether the untrained network predicts its prior (``model.prior`` with ``start_at_prior``)."""
        return self.config.prior != "none" and self.config.start_at_prior

    @property
    def query_nets(self) -> list[nn.Sequential]:
        """The query network of each expert (one for the thesis's CNMP)."""
        return [self.query] if self.config.experts == 1 else list(self.query)

    def context(self, batch: int, params: torch.Tensor | None, image: torch.Tensor | None) -> torch.Tensor:
        """gamma (B, P) and image (B, H, W[, C]) -> context (B, P + image_features)."""
        parts = []
        if self.config.param_dim:
            parts.append(params)
        if self.image_encoder is not None:
            parts.append(self.image_encoder(image))
        if not parts:
            return torch.zeros(batch, 0, device=self.encoder[0].weight.device)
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

    def decode(self, query_t: torch.Tensor, r: torch.Tensor, context: torch.Tensor, expert: int = 0):
        """query_t (B, m, 1), r (B, m or 1, latent), context (B, C) -> mu, sigma (B, m, D) of ``expert``."""
        m = query_t.shape[1]
        ctx = context.unsqueeze(1).expand(-1, m, -1)
        out = self.query_nets[expert](torch.cat([query_t, r.expand(-1, m, -1), ctx], dim=-1))
        mu, raw_sigma = out.chunk(2, dim=-1)
        return mu, self.config.sigma_min + F.softplus(raw_sigma)

    def gate_log_probabilities(self, r_mean: torch.Tensor) -> torch.Tensor:
        """The plain mean r (B, 1, latent) -> each expert's log-probability (B, K) (zeros (B, 1), K = 1)."""
        if self.config.experts == 1:
            return torch.zeros(r_mean.shape[0], 1, device=r_mean.device, dtype=r_mean.dtype)
        return torch.log_softmax(self.gate(r_mean[:, 0]), dim=-1)

    def forward(self, batch: Batch, sigma_lw: float | None = None, experts: bool = False):
        """Predict mu, sigma (B, m, D) at ``batch.query_t`` from its observations (see ``encode``), with the
        most probable expert of each sample; ``experts=True``: every expert's mu, sigma (B, K, m, D) and
        the gate's log-probabilities (B, K).

        ``sigma_lw`` overrides the configured aggregation width for this call (query-time change, §7.6).
        """
        context = self.context(batch.obs_t.shape[0], batch.params, batch.image)
        r_i = self.encode(batch.obs_t, batch.obs_y, batch.obs_dim_mask, context)
        width = self.config.sigma_lw if sigma_lw is None else sigma_lw
        r = self.aggregate(r_i, batch.obs_t, batch.obs_mask, batch.query_t, width)
        shift = 0.0
        if self.config.prior == "shifted":
            shift = observed_shift(
                batch.obs_t, batch.obs_y, batch.obs_dim_mask, batch.obs_mask, batch.query_t
            )
        if self.config.experts == 1 and not experts:
            mu, sigma = self.decode(batch.query_t, r, context)
            return mu + shift, sigma
        r_mean = r if width is None else self.aggregate(r_i, batch.obs_t, batch.obs_mask, batch.query_t)
        log_probs = self.gate_log_probabilities(r_mean)
        outs = [self.decode(batch.query_t, r, context, k) for k in range(self.config.experts)]
        mu, sigma = torch.stack([o[0] for o in outs], dim=1), torch.stack([o[1] for o in outs], dim=1)
        mu = mu + (shift.unsqueeze(1) if torch.is_tensor(shift) else shift)
        if experts:
            return mu, sigma, log_probs
        chosen = log_probs.argmax(dim=-1)[:, None, None, None].expand(-1, 1, *mu.shape[2:])
        return mu.gather(1, chosen)[:, 0], sigma.gather(1, chosen)[:, 0]

    def frozen_layout(self, expert: int | None = None) -> FrozenLayout:
        """The network with the query network of ``expert`` (None: the one network of K = 1) as the
        compiled inference path runs it; a ValueError for a layer it cannot run."""
        c = self.config
        if expert is None and c.experts > 1:
            raise ValueError(
                f"a network of {c.experts} experts is frozen one expert at a time (FrozenExperts)"
            )
        encoder = _dense(self.encoder, "encoder")
        first, *rest = _dense(self.query_nets[expert or 0], "query network")
        if not first.relu:
            raise ValueError("query network: the frozen path needs a ReLU after the first layer")
        w = first.weight  # (1 + latent + C, H): the columns of [t_q, r, context]
        return FrozenLayout(
            encoder=encoder,
            query_t=w[0].copy(),
            query_r=w[1 : 1 + c.latent].copy(),
            query_context=w[1 + c.latent :].copy(),
            query_bias=first.bias,
            query_rest=rest,
            sm_dim=c.sm_dim,
            latent=c.latent,
            context_dim=self.context_dim,
            sigma_min=c.sigma_min,
        )


def parameter_shapes(config: CNMPConfig) -> dict[str, tuple[int, ...]]:
    """The shape of each tensor in ``CNMP(config).state_dict()``, found without allocating any (on
    PyTorch's meta device): what a weights file must hold, and what a network of ``config`` costs."""
    with torch.device("meta"):
        return {key: tuple(value.shape) for key, value in CNMP(config).state_dict().items()}
