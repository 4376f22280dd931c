"""cnmp: Conditional Neural Movement Primitives (Seker et al.) as a library and a command-line tool.

The pipeline: ``record`` -> ``load_demos`` -> ``train`` -> ``Predictor``; every name is importable here.
"""

from cnmp_cli.config import Config, compose_config
from cnmp_cli.data.format import Channel, Demo, DemoSet, DemoWriter, load_demos
from cnmp_cli.data.tasks import TASKS, Task, get_task
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.cnmp import CNMP, CNMPConfig
from cnmp_cli.predict import Observation, Prediction, Predictor
from cnmp_cli.record import record
from cnmp_cli.train import train

__all__ = [
    "CNMP",
    "CNMPConfig",
    "Channel",
    "CnmpError",
    "Config",
    "Demo",
    "DemoSet",
    "DemoWriter",
    "Observation",
    "Prediction",
    "Predictor",
    "TASKS",
    "Task",
    "compose_config",
    "get_task",
    "load_demos",
    "record",
    "train",
]
