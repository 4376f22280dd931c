"""Training: ``train`` writes a run folder ``runs/<task>/<stamp>/`` (``run.py`` owns its files:
``config.yaml`` resolved, ``overrides.yaml``, ``metrics.csv``, ``model.safetensors``/``model.json`` the best
model by validation, ``last.safetensors``/``last.json`` the latest state with optimizer and RNG, for
``trainer.resume``).

The modules: ``loop`` (``train``), ``steps`` (one update), ``validation``, ``splits`` (which demos train),
``resume``, ``distributed`` (device, ``torchrun``, memory), ``signals`` (a clean stop).
"""

from cnmp_cli.train.distributed import Distributed, check_fits_memory, choose_device
from cnmp_cli.train.loop import TrainingState, TrainResult, train
from cnmp_cli.train.resume import RESUMABLE
from cnmp_cli.train.signals import StopRequest, TrainingInterrupted
from cnmp_cli.train.splits import VALID_SPLIT, train_valid_demos
from cnmp_cli.train.steps import learning_rate, make_optimizer, optimization_step, training_batch
from cnmp_cli.train.validation import validation_mae

__all__ = [
    "RESUMABLE",
    "VALID_SPLIT",
    "Distributed",
    "StopRequest",
    "TrainResult",
    "TrainingInterrupted",
    "TrainingState",
    "check_fits_memory",
    "choose_device",
    "learning_rate",
    "make_optimizer",
    "optimization_step",
    "train",
    "train_valid_demos",
    "training_batch",
    "validation_mae",
]
