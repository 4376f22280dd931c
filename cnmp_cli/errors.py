"""The one exception type that reaches the user as a single line and exit code 2."""


class CnmpError(Exception):
    """Bad input from the user: a file, key or value that is not what was expected.

    The message names the offending file/key/value and what was expected; the CLI prints it
    on one line and exits with code 2, without a traceback.
    """
