"""Where training runs: the device, this process's place in a ``torchrun`` job, and whether the network
fits this machine's memory."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import torch

from cnmp_cli.config import TrainerConfig
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.cnmp import CNMPConfig, parameter_shapes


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


def choose_device(name: str) -> torch.device:
    """``trainer.device``: cpu, cuda, or auto (cuda where there is one)."""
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
    units = config.hidden * (config.encoder_layers + config.experts * config.query_layers) + config.latent
    batch = 4 * 3 * tr.batch_size * (tr.n_max + tr.n_targets) * units
    need, have = 4 * 4 * count + batch, os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > have:
        what = "parameters" if 16 * count > batch else "activations per batch"
        raise CnmpError(
            f"model.hidden={config.hidden}, model.latent={config.latent}, "
            + (f"model.experts={config.experts}, " if config.experts > 1 else "")
            + f"trainer.batch_size={tr.batch_size}: the network would have {count:.3g} parameters "
            f"({need / 2**30:.3g} GiB to train, mostly {what}), more than this machine's "
            f"{have / 2**30:.3g} GiB of memory"
        )
