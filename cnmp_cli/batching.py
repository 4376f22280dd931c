"""Demonstrations as padded tensors, and vectorized sampling of training batches (thesis §6.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from cnmp_cli.data.format import Demo
from cnmp_cli.model.checkpoint import ModelSpec


@dataclass
class Batch:
    """One training batch in network units: B samples, n observation slots, m targets, D SM dims."""

    obs_t: torch.Tensor  # (B, n, 1)
    obs_y: torch.Tensor  # (B, n, D)
    obs_dim_mask: torch.Tensor  # (B, n, D) 1 where the dim is observed
    obs_mask: torch.Tensor  # (B, n) 1 for a valid slot
    query_t: torch.Tensor  # (B, m, 1)
    target_y: torch.Tensor  # (B, m, D)
    params: torch.Tensor | None  # (B, P)
    image: torch.Tensor | None  # (B, H, W[, C]) uint8

    def rows(self, which: slice) -> Batch:
        """The samples ``which`` of the batch (a process's share of the global batch)."""
        if which == slice(0, self.obs_t.shape[0]):
            return self
        return Batch(*(None if v is None else v[which] for v in vars(self).values()))


def normalization(demos: list[Demo], sm_channels, param_dim: int):
    """Per-dim mean and std of the SM values (D,) and of the params (P,), over ``demos``.

    A dim's std is floored at 5 % of the largest std of its channel (an almost constant joint would
    otherwise turn tiny deviations into huge normalized errors); constant channels keep std 1.
    """
    sm = np.concatenate([d.sm(sm_channels) for d in demos])
    sm_mean, sm_std = sm.mean(0), sm.std(0)
    start = 0
    for c in sm_channels:
        block = sm_std[start : start + c.dim]
        sm_std[start : start + c.dim] = np.maximum(block, 0.05 * block.max())
        start += c.dim
    if param_dim:
        params = np.stack([d.params for d in demos])
        p_mean, p_std = params.mean(0), params.std(0)
    else:
        p_mean = p_std = np.zeros(0, dtype=np.float32)
    floor = lambda s: np.where(s > 1e-6, s, 1.0).astype(np.float32)  # noqa: E731
    return sm_mean.astype(np.float32), floor(sm_std), p_mean.astype(np.float32), floor(p_std)


class DemoTensors:
    """Demos padded to the longest: ``t`` (J, L) phase in [0, 1], ``sm`` (J, L, D) normalized,
    ``lengths`` (J,), ``params`` (J, P) normalized, ``images`` (J, L, H, W[, C]) uint8 (or (J, 1, ...) when
    no demo's image changes over time) or None."""

    def __init__(self, demos: list[Demo], spec: ModelSpec, device: str | torch.device = "cpu") -> None:
        lengths = [d.num_samples for d in demos]
        J, L, D = len(demos), max(lengths), spec.config.sm_dim
        t = np.ones((J, L), dtype=np.float32)
        sm = np.zeros((J, L, D), dtype=np.float32)
        for j, d in enumerate(demos):
            t[j, : lengths[j]] = d.phase()
            sm[j, : lengths[j]] = (d.sm(spec.sm_channels) - spec.sm_mean) / spec.sm_std
        self.device = torch.device(device)
        self.t = torch.from_numpy(t).to(self.device)
        self.sm = torch.from_numpy(sm).to(self.device)
        self.lengths = torch.tensor(lengths, device=self.device)
        self.params = None
        if spec.param_channels:
            params = np.stack([(d.params - spec.param_mean) / spec.param_std for d in demos])
            self.params = torch.from_numpy(params.astype(np.float32)).to(self.device)
        self.images = None
        if spec.image_channel is not None:
            frames = [d.obs[spec.image_channel.name] for d in demos]
            # a scene image that never changes within a demo is held once per demo, not once per step
            static = all(np.array_equal(f, np.broadcast_to(f[:1], f.shape)) for f in frames)
            images = np.zeros((J, 1 if static else L, *frames[0].shape[1:]), dtype=np.uint8)
            for j, f in enumerate(frames):
                images[j, : 1 if static else lengths[j]] = f[:1] if static else f
            self.images = torch.from_numpy(images).to(self.device)

        # (n_channels, D): which SM dims belong to which channel, to hide whole channels at once
        dims = np.cumsum([0] + [c.dim for c in spec.sm_channels])
        groups = np.zeros((len(spec.sm_channels), D), dtype=np.float32)
        for i in range(len(spec.sm_channels)):
            groups[i, dims[i] : dims[i + 1]] = 1.0
        self.channel_dims = torch.from_numpy(groups).to(self.device)

    def image_at(self, demo: torch.Tensor, step: torch.Tensor) -> torch.Tensor | None:
        """The images (B, H, W[, C]) of demos ``demo`` (B,) at sample indices ``step`` (B,)."""
        if self.images is None:
            return None
        return self.images[demo, step if self.images.shape[1] > 1 else torch.zeros_like(step)]

    def __len__(self) -> int:
        return len(self.lengths)

    def sample(
        self,
        gen: torch.Generator,
        batch_size: int,
        n_max: int,
        n_targets: int,
        channel_subset_prob: float,
        n_min: int = 1,
    ) -> Batch:
        """B random demos; per sample n in [n_min, n_max] random observations and ``n_targets`` targets."""
        dev = self.device
        demo = torch.randint(len(self), (batch_size,), generator=gen, device=dev)
        length = self.lengths[demo].unsqueeze(1)  # (B, 1)
        obs_idx = (torch.rand(batch_size, n_max, generator=gen, device=dev) * length).long()
        tgt_idx = (torch.rand(batch_size, n_targets, generator=gen, device=dev) * length).long()
        n_obs = torch.randint(n_min, n_max + 1, (batch_size, 1), generator=gen, device=dev)
        obs_mask = (torch.arange(n_max, device=dev).unsqueeze(0) < n_obs).float()
        rows = demo.unsqueeze(1)
        n_channels = self.channel_dims.shape[0]
        shown = torch.rand(batch_size, n_max, n_channels, generator=gen, device=dev) < 0.5
        keep_one = torch.nn.functional.one_hot(
            torch.randint(n_channels, (batch_size, n_max), generator=gen, device=dev), n_channels
        ).bool()
        shown = shown | keep_one  # a subset is never empty
        use_subset = torch.rand(batch_size, n_max, 1, generator=gen, device=dev) < channel_subset_prob
        channel_mask = torch.where(use_subset, shown, torch.ones_like(shown)).float()
        return Batch(
            obs_t=self.t[rows, obs_idx].unsqueeze(-1),
            obs_y=self.sm[rows, obs_idx],
            obs_dim_mask=channel_mask @ self.channel_dims,
            obs_mask=obs_mask,
            query_t=self.t[rows, tgt_idx].unsqueeze(-1),
            target_y=self.sm[rows, tgt_idx],
            params=self.params[demo] if self.params is not None else None,
            image=self.image_at(demo, obs_idx[:, 0]),
        )
