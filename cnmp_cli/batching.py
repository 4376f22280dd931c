"""Demonstrations as padded tensors, and vectorized sampling of training batches (thesis §6.1)."""

from __future__ import annotations

import numpy as np
import torch

from cnmp_cli.data.format import Demo
from cnmp_cli.model.cnmp import Batch
from cnmp_cli.model.spec import ModelSpec

BEND_WIDTH = 0.1  # default std in phase of trainer.bend_noise's bump (trainer.bend_width)


class DemoTensors:
    """Demos padded to the longest: ``t`` (J, L) phase in [0, 1], ``sm`` (J, L, D) normalized,
    ``lengths`` (J,), ``params`` (J, P) normalized, ``images`` (J, L, H, W[, C]) uint8 (or (J, 1, ...) when
    no demo's image changes over time) or None."""

    def __init__(self, demos: list[Demo], spec: ModelSpec, device: str | torch.device = "cpu") -> None:
        lengths = [d.num_samples for d in demos]
        J, L, D = len(demos), max(lengths), spec.config.sm_dim
        t = np.ones((J, L), dtype=np.float32)
        sm = np.zeros((J, L, D), dtype=np.float32)
        params = np.stack([spec.norm.params(d.params) for d in demos]) if spec.param_channels else None
        for j, d in enumerate(demos):
            t[j, : lengths[j]] = d.phase()
            gamma = params[j] if params is not None else None
            sm[j, : lengths[j]] = spec.norm.sm(d.sm(spec.sm_channels), d.phase(), gamma)
        self.device = torch.device(device)
        self.t = torch.from_numpy(t).to(self.device)
        self.sm = torch.from_numpy(sm).to(self.device)
        self.lengths = torch.tensor(lengths, device=self.device)
        self.params = None
        if params is not None:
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
        dims = spec.offsets
        groups = np.zeros((len(spec.sm_channels), D), dtype=np.float32)
        for i in range(len(spec.sm_channels)):
            groups[i, dims[i] : dims[i + 1]] = 1.0
        self.channel_dims = torch.from_numpy(groups).to(self.device)

    def image_at(self, demo: torch.Tensor, step: torch.Tensor) -> torch.Tensor | None:
        """The images (B, H, W[, C]) of demos ``demo`` (B,) at sample indices ``step`` (B,)."""
        if self.images is None:
            return None
        return self.images[demo, step if self.images.shape[1] > 1 else torch.zeros_like(step)]

    def index_at(self, demo: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
        """The sample indices (B, N) of demos ``demo`` (B,): the first sample at or after ``phase`` (B, N),
        the last one beyond it."""
        index = torch.searchsorted(self.t[demo].contiguous(), phase.contiguous())
        return torch.minimum(index, (self.lengths[demo] - 1).unsqueeze(1))

    def nearest_demo(
        self, phase: torch.Tensor, value: torch.Tensor, shows: torch.Tensor, demo: torch.Tensor
    ) -> torch.Tensor:
        """For each sample, the demo (B,) whose SM values at ``phase`` (B,) are nearest to ``value`` (B, D)
        in the dims ``shows`` (B, D) marks, its task parameters' distance from those of ``demo`` (B,)
        added (normalized units: on a task whose demos each have their own parameters this mostly keeps
        ``demo``); ``demo`` itself unless another is strictly nearer (ties, e.g. a dim that every demo
        shares, and samples that show nothing keep their own)."""
        J = len(self)
        every = torch.arange(J, device=self.device)
        at = self.index_at(every, phase.unsqueeze(0).expand(J, -1))  # (J, B)
        sm = self.sm[every.unsqueeze(1), at].transpose(0, 1)  # (B, J, D): each demo at each phase
        distance = (((sm - value[:, None]) ** 2) * shows[:, None]).sum(-1)  # (B, J)
        if self.params is not None:
            distance = distance + ((self.params[None] - self.params[demo][:, None]) ** 2).sum(-1)
        nearest = distance.min(dim=1)
        own = distance.gather(1, demo.unsqueeze(1))[:, 0]
        return torch.where(nearest.values < own, nearest.indices, demo)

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
        obs_noise: float = 0.0,
        bend_noise: float = 0.0,
        bend_nearest: bool = False,
        bend_width: float = BEND_WIDTH,
    ) -> Batch:
        """B random demos; per sample n in [n_min, n_max] random observations and ``n_targets`` targets;
        ``obs_noise`` > 0 adds Gaussian noise of that std (network units) to the observed values only;
        ``bend_noise`` > 0 bends each sample's demo, observations and targets alike, by a bump of Gaussian
        height (that std, per SM dim) and width ``bend_width`` in phase centred on its first observation,
        so that the demo passes through an observation off it and returns to itself away from it (a dim
        that observation hides, or a sample without observations, is not bent); ``bend_nearest`` then makes
        the sample the demo nearest to that bent observation (``nearest_demo``; chosen on the value before
        ``obs_noise``), bent through it, so that an observation between two modes is labelled with the mode
        it is nearer to."""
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
        obs_t, query_t = self.t[rows, obs_idx].unsqueeze(-1), self.t[rows, tgt_idx].unsqueeze(-1)
        obs_y, target_y = self.sm[rows, obs_idx], self.sm[rows, tgt_idx]
        if obs_noise > 0:  # drawn only then: a run without noise keeps its random stream
            obs_y = obs_y + obs_noise * torch.randn(obs_y.shape, generator=gen, device=dev)
        obs_dim_mask = channel_mask @ self.channel_dims  # (B, n_max, D)
        if bend_noise > 0:
            height = bend_noise * torch.randn(batch_size, 1, obs_y.shape[-1], generator=gen, device=dev)
            # (B, 1, D): the bump goes through the first observation where it shows a dim, else nowhere
            shows = obs_mask[:, :1, None] * obs_dim_mask[:, :1]
            height = height * shows
            centre = obs_t[:, :1]  # (B, 1, 1)
            if bend_nearest:
                noise = obs_y - self.sm[rows, obs_idx]  # (B, n_max, D): the observation noise, if any
                bent = self.sm[demo, obs_idx[:, 0]] + height[:, 0]  # (B, D): the bent first observation
                demo = self.nearest_demo(centre[:, 0, 0], bent, shows[:, 0], demo)
                rows = demo.unsqueeze(1)
                obs_idx, tgt_idx = self.index_at(demo, obs_t[..., 0]), self.index_at(demo, query_t[..., 0])
                obs_t, query_t = self.t[rows, obs_idx].unsqueeze(-1), self.t[rows, tgt_idx].unsqueeze(-1)
                obs_y, target_y = self.sm[rows, obs_idx] + noise, self.sm[rows, tgt_idx]
                height = (bent - self.sm[demo, obs_idx[:, 0]])[:, None] * shows
                centre = obs_t[:, :1]

            def bump(at: torch.Tensor) -> torch.Tensor:  # (B, N, 1) phases -> (B, N, D) shifts
                return height * torch.exp(-0.5 * ((at - centre) / bend_width) ** 2)

            obs_y, target_y = obs_y + bump(obs_t), target_y + bump(query_t)
        return Batch(
            obs_t=obs_t,
            obs_y=obs_y,
            obs_dim_mask=obs_dim_mask,
            obs_mask=obs_mask,
            query_t=query_t,
            target_y=target_y,
            params=self.params[demo] if self.params is not None else None,
            image=self.image_at(demo, obs_idx[:, 0]),
        )
