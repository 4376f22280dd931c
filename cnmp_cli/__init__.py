"""cnmp: Conditional Neural Movement Primitives (Seker et al.) as a library and a command-line tool.

The pipeline: ``record`` -> ``load_demos`` -> ``train`` -> ``Predictor``; every name is importable here.
The names are resolved on first use (PEP 562), so that ``import cnmp_cli`` and ``cnmp --help`` load no
torch, numba or h5py.
"""

from __future__ import annotations

import importlib
import sys
import types

_EXPORTS = {
    "CNMP": "cnmp_cli.model.cnmp",
    "CNMPConfig": "cnmp_cli.model.cnmp",
    "Channel": "cnmp_cli.data.format",
    "CnmpError": "cnmp_cli.errors",
    "Config": "cnmp_cli.config",
    "Demo": "cnmp_cli.data.format",
    "DemoSet": "cnmp_cli.data.format",
    "DemoWriter": "cnmp_cli.data.format",
    "Observation": "cnmp_cli.predict",
    "Prediction": "cnmp_cli.predict",
    "Predictor": "cnmp_cli.predict",
    "Run": "cnmp_cli.run",
    "Task": "cnmp_cli.tasks",
    "compose_config": "cnmp_cli.config",
    "execute": "cnmp_cli.execute",
    "get_task": "cnmp_cli.tasks",
    "load_demos": "cnmp_cli.data.format",
    "record": "cnmp_cli.record",
    "task_names": "cnmp_cli.tasks",
    "train": "cnmp_cli.train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'cnmp_cli' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__


class _Package(types.ModuleType):
    """Keeps ``cnmp_cli.record``, ``.train`` and ``.execute`` the functions when their modules load
    (importing a submodule would otherwise set the package attribute of the same name to the module)."""

    def __setattr__(self, name: str, value) -> None:
        if not (name in _EXPORTS and isinstance(value, types.ModuleType)):
            super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
