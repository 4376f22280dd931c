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
