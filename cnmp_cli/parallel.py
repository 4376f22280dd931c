"""The tool's one parallel path: jobs through joblib, on local worker processes (``loky``) or on a Ray
cluster (``ray``: ``RAY_ADDRESS`` names it, a local Ray instance when unset).

``ordered(fn, items, workers)`` yields ``fn(item)`` in the order of ``items`` whatever the backend, so a
caller that writes the results (``record``) writes what a serial run would. Each job gets a thread budget
(the cores over the workers), so jobs and the numerical libraries' threads never oversubscribe the cores.
"""

from __future__ import annotations

import itertools
import logging
import os
import re
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from cnmp_cli.errors import CnmpError, WorkerLost

BACKENDS = ("loky", "ray")
LAUNCHERS = ("local", "slurm", "submitit-local")  # where a training runs: here, or a submitit job
RAY_ROUND = 4  # jobs per worker in one round on Ray (the results of a round are written together)


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def resolve_workers(workers: int | str, option: str = "--workers") -> int:
    """``workers`` as a count: an integer >= 1, or ``"auto"`` for the cores."""
    if isinstance(workers, str):
        if workers.strip() == "auto":
            return cores()
        try:
            workers = int(workers)
        except ValueError:
            raise CnmpError(f"{option} {workers}: expected a number of workers >= 1 or 'auto'") from None
    if isinstance(workers, bool) or workers < 1:
        raise CnmpError(f"{option} {workers}: expected a number of workers >= 1 or 'auto'")
    return int(workers)


def check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise CnmpError(f"--backend {backend}: expected one of {', '.join(BACKENDS)}")
    return backend


def threads_per_job(workers: int) -> int:
    """The thread budget of one of ``workers`` jobs side by side: the cores shared out, at least 1."""
    return max(1, cores() // workers)


def ordered(fn: Callable, items: Iterable, workers: int = 1, backend: str = "loky") -> Iterator:
    """``fn(item)`` for each item, in order. One local worker runs in this process; more run as joblib jobs
    (each with ``threads_per_job`` threads). A worker process that dies raises ``WorkerLost``; an exception
    inside ``fn`` reaches the caller as it was raised."""
    check_backend(backend)
    if workers == 1 and backend == "loky":
        for item in items:
            yield fn(item)
        return
    import joblib
    from joblib.externals.loky.process_executor import TerminatedWorkerError

    threads = threads_per_job(workers)
    if backend == "ray":
        _start_ray()
    try:
        limits = {"inner_max_num_threads": threads} if backend == "loky" else {}  # Ray sets its own
        with joblib.parallel_config(backend=backend, n_jobs=workers, **limits):
            if backend == "loky":
                jobs = joblib.Parallel(return_as="generator", pre_dispatch="2*n_jobs")
                yield from jobs(joblib.delayed(_with_threads)(fn, item, threads) for item in items)
                return
            # joblib's Ray backend returns lists only: run the jobs in rounds, each yielded in order
            jobs = joblib.Parallel()
            items = iter(items)
            while chunk := list(itertools.islice(items, RAY_ROUND * workers)):
                yield from jobs(joblib.delayed(_with_threads)(fn, item, threads) for item in chunk)
    except TerminatedWorkerError as exc:
        codes = re.search(r"exit codes of the workers are (\{.*?\})", str(exc))
        how = f"exit codes {codes.group(1)}" if codes else "killed, crashed or out of memory"
        raise WorkerLost(f"a worker process died ({how})") from None
    except Exception as exc:
        if type(exc).__module__.startswith("ray.") and "Died" in type(exc).__name__:
            raise WorkerLost(f"a Ray worker died ({first_line(exc)})") from None
        raise


def _with_threads(fn: Callable, item, threads: int):
    """Run one job with the BLAS/OpenMP pools, and torch's when loaded, held to ``threads`` threads."""
    import sys

    from threadpoolctl import threadpool_limits

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    with threadpool_limits(threads):
        return fn(item)


def _start_ray() -> None:
    """Connect to the Ray cluster at ``RAY_ADDRESS``, or start a local one, and register joblib's Ray
    backend (needs the ``ray`` extra)."""
    try:
        import ray
        from ray.util.joblib import register_ray
    except ImportError:
        raise CnmpError("--backend ray: needs the package ray (pip install -e '.[ray]')") from None
    if not ray.is_initialized():
        address = os.environ.pop("RAY_ADDRESS", "").strip() or None
        local = {} if address else {"num_cpus": cores()}
        ray.init(
            address=address, include_dashboard=False, log_to_driver=False, logging_level="warning", **local
        )
    register_ray()
    # joblib passes a process context that Ray's pool ignores, and Ray warns about it on every round
    logging.getLogger("ray.util.multiprocessing.pool").setLevel(logging.ERROR)


def first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def check_launcher(launcher: str) -> str:
    if launcher not in LAUNCHERS:
        raise CnmpError(f"--launcher {launcher}: expected one of {', '.join(LAUNCHERS)}")
    return launcher


def submitted(fn: Callable, args: tuple, launcher: str, folder: Path):
    """``fn(*args)`` run as a submitit job and its result: on SLURM (``launcher="slurm"``; the partition
    from ``CNMP_SLURM_PARTITION`` when set) or in a local subprocess (``"submitit-local"``). The job's
    logs and pickles are kept under ``folder``. Needs the ``slurm`` extra."""
    check_launcher(launcher)
    try:
        import submitit
    except ImportError:
        raise CnmpError(
            f"--launcher {launcher}: needs the package submitit (pip install -e '.[slurm]')"
        ) from None
    executor = submitit.AutoExecutor(
        folder=folder, cluster="local" if launcher == "submitit-local" else "slurm"
    )
    params = {"timeout_min": 24 * 60, "cpus_per_task": cores() if launcher == "submitit-local" else 4}
    if launcher == "slurm" and os.environ.get("CNMP_SLURM_PARTITION"):
        params["slurm_partition"] = os.environ["CNMP_SLURM_PARTITION"]
    executor.update_parameters(**params)
    job = executor.submit(fn, *args)
    try:
        return job.result()
    except submitit.core.utils.FailedJobError as exc:
        raise CnmpError(
            f"--launcher {launcher}: the job failed; its log is under {folder} ({first_line(exc)})"
        ) from None
