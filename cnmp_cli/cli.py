"""The ``cnmp`` command line: the app (its commands are ``cnmp_cli.commands``, one module per group, each
thin over the library function of the same name), the exit codes and the signals."""

from __future__ import annotations

import errno
import os
import sys
import warnings
from pathlib import Path

from cnmp_cli.commands import app
from cnmp_cli.commands.common import err_console, say
from cnmp_cli.errors import CnmpError, missing_extra

__all__ = ["app", "main"]

EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_CLOSED_PIPE = 0, 2, 70, 141  # 1: EXIT_NOT_ACHIEVED (commands)
# OS errors on a path the user gave: no permission, a read-only place, a folder where a file goes, no room
USER_OS_ERRORS = {
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.EISDIR,
    errno.ENOTDIR,
    errno.ENOSPC,
    errno.EDQUOT,
    errno.ENAMETOOLONG,
}


def main() -> None:
    """Entry point. Exit codes: 0 success, 1 task not achieved (execute), 2 bad input (one line naming it),
    130 / 143 interrupted by SIGINT / SIGTERM, 70 an internal error (one line pointing to a log file that
    holds the traceback), 75 a worker process died (what was complete is kept; rerun to resume), 141 the
    reader of its output went away (``| head``), as for a program that SIGPIPE stopped."""
    import signal

    from typer import Abort
    from typer._click.exceptions import NoArgsIsHelpError, UsageError  # typer's own copy of click's
    from typer._click.utils import PacifyFlushWrapper

    signal.signal(signal.SIGTERM, _raise_terminated)
    warnings.simplefilter("ignore", RuntimeWarning)  # numpy's overflow notes: the checks name the value
    try:
        code = app(standalone_mode=False) or 0
    except SystemExit as stop:  # rich and typer exit 1 on a closed pipe (stdout wrapped or sent to
        # /dev/null first), and nothing else here raises SystemExit(1): tell it from "not achieved"
        closed_pipe = stop.code == 1 and (isinstance(sys.stdout, PacifyFlushWrapper) or _stdout_is_devnull())
        sys.exit(EXIT_CLOSED_PIPE if closed_pipe else stop.code)
    except NoArgsIsHelpError as exc:
        err_console.print(exc.format_message(), markup=False, highlight=False)
        sys.exit(EXIT_BAD_INPUT)
    except UsageError as exc:  # a bad option or argument: one line, as for every bad input
        err_console.print(f"error: {exc.format_message()}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(EXIT_BAD_INPUT)
    except Abort:
        err_console.print("interrupted", markup=False, highlight=False)
        sys.exit(130)
    except CnmpError as exc:  # one line, even where a library's message it quotes has several
        message = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        say(f"error: {message}")
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        err_console.print("interrupted", markup=False, highlight=False)
        sys.exit(130)
    except Terminated:
        err_console.print("terminated", markup=False, highlight=False)
        sys.exit(143)
    except BrokenPipeError:  # `cnmp ... | head -1`: the reader left; what the command writes is written
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        sys.exit(EXIT_CLOSED_PIPE)
    except ImportError as exc:
        words = sys.argv[1:3] if sys.argv[1:2] == ["import"] else sys.argv[1:2]  # the command (and its kind)
        line = missing_extra(exc, " ".join(["cnmp", *words]))
        if line is None:
            _internal_error(exc)
        say(f"error: {line}")
        sys.exit(EXIT_BAD_INPUT)
    except OSError as exc:
        if exc.errno not in USER_OS_ERRORS or not exc.filename:
            _internal_error(exc)
        # a folder or file the user named cannot be used as asked: theirs to fix, not a bug
        err_console.print(f"error: {exc.filename}: {exc.strerror}", markup=False, highlight=False)
        sys.exit(EXIT_BAD_INPUT)
    except Exception as exc:  # a bug: the traceback goes to a file, one line to the user
        _internal_error(exc)
    sys.exit(code)


def _stdout_is_devnull() -> bool:
    try:
        out, null = os.fstat(sys.__stdout__.fileno()), os.stat(os.devnull)
    except (OSError, ValueError, AttributeError):
        return False
    return (out.st_dev, out.st_ino) == (null.st_dev, null.st_ino)


def _internal_error(exc: BaseException) -> None:
    log = _write_traceback()
    err_console.print(
        f"internal error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''} "
        f"(traceback in {log}; please report it)",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    sys.exit(EXIT_INTERNAL)


class Terminated(Exception):
    """SIGTERM, raised where the process is (training turns it into a stop at a step boundary)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def _write_traceback() -> Path:
    """The current exception's traceback, in a log file under the system's temporary folder."""
    import tempfile
    import time
    import traceback

    path = Path(tempfile.gettempdir()) / f"cnmp-error-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    path.write_text(f"cnmp {' '.join(sys.argv[1:])}\n\n{traceback.format_exc()}")
    return path


if __name__ == "__main__":
    main()
