"""The exception types that reach the user as a single line and a documented exit code."""


class CnmpError(Exception):
    """Bad input from the user: a file, key or value that is not what was expected.

    The message names the offending file/key/value and what was expected; the CLI prints it
    on one line and exits with ``exit_code`` (2), without a traceback.
    """

    exit_code = 2


class WorkerLost(CnmpError):
    """A worker process died under a parallel job (killed, out of memory): what was complete is kept, and
    rerunning the same command resumes. Exit code 75 (a temporary failure: try again)."""

    exit_code = 75


# the optional dependencies (top-level module -> the extra of cnmp that installs it); the core install
# records, trains, predicts and executes without any of them
EXTRAS = {
    "onnx": "onnx",
    "onnxscript": "onnx",
    "onnxruntime": "onnx",
    "rosbags": "import",
    "pyarrow": "import",
    "av": "import",
    "movement_primitives": "reproduce",
    "pytransform3d": "reproduce",
    "gmr": "reproduce",
    "sklearn": "reproduce",
    "tensorboard": "logging",
    "mlflow": "logging",
    "ray": "ray",
    "submitit": "slurm",
}


def missing_extra(exc: ImportError, what: str) -> str | None:
    """The one line for ``what`` (e.g. "cnmp import rosbag") needing an optional dependency that is not
    installed, naming the extra that brings it; None when ``exc`` is about another module."""
    module = (getattr(exc, "name", None) or "").split(".")[0]
    if module not in EXTRAS:
        return None
    extra = EXTRAS[module]
    return f"{what} needs {module}, which is not installed: pip install 'cnmp[{extra}]' (the {extra} extra)"


def require_extra(extra: str, what: str) -> None:
    """One error line, before any work, when a module of cnmp's ``extra`` is not installed."""
    import importlib.util

    for module, needed_by in EXTRAS.items():
        if needed_by != extra:
            continue
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise CnmpError(missing_extra(ModuleNotFoundError(name=module), what))
